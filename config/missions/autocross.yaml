# Autocross: one lap of an unknown track, as fast as the known lane allows.
# The local path cuts its turns inside the lane (planning.local_line.race_*), and the MPC, which previews the
# path's curvature, steers it (pure pursuit lagged the cut line's faster curvature changes).
controller: mpc
cut_turns: true
