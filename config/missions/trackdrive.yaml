# Trackdrive: 10 laps, the raceline once the map is closed.
# The MPC steers on the raceline, pure pursuit on the exploration lap (see MissionParams.controller).
controller: mpc_raceline
