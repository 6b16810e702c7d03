"""One settings tree: ``config/*.yaml`` loaded into pydantic models.

Files and the sections they fill:

* ``vehicle.yaml``    -> ``vehicle``   (:class:`autonomy.vehicle.params.VehicleParams`)
* ``sensors.yaml``    -> ``sensors``   (:class:`autonomy.sim.params.SensorsParams`)
* ``sim.yaml``        -> ``sim``       (:class:`autonomy.sim.params.SimParams`)
* ``autonomy.yaml``   -> ``perception``, ``estimation``, ``planning``, ``control``, ``safety``
* ``server.yaml``     -> ``server``, ``telemetry``, ``record``, ``can``
* ``missions/*.yaml`` -> ``missions[NAME]`` (:class:`autonomy.planning.params.MissionParams`)

Stage parameters live beside their stage and declare their range and unit with :func:`param`. A bad value
fails with :class:`ConfigError` naming the file, the key and the allowed range. Settings are passed in,
never imported as globals; live edits go through :meth:`Settings.updated`, which validates the whole tree
and returns a new object (the caller swaps it in atomically at the next cycle) or raises and changes nothing.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from autonomy.msgs import Mission

CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"


def param(
    default: Any,
    lo: float | None = None,
    hi: float | None = None,
    unit: str = "",
    desc: str = "",
    tunable: bool = False,
) -> Any:
    """A settings field with an allowed range ``[lo, hi]``, a unit and whether it may be edited live."""
    extra: dict[str, Any] = {"unit": unit, "tunable": tunable}
    return Field(default, ge=lo, le=hi, description=desc, json_schema_extra=extra)


class Params(BaseModel):
    """Base of every settings section: unknown keys are errors, assignments are validated."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False)


class ConfigError(ValueError):
    """A settings file or edit is invalid. ``errors`` holds one line per problem."""

    def __init__(self, errors: list[str]) -> None:
        super().__init__("\n".join(errors))
        self.errors = errors


# ---------------------------------------------------------------------------------- I/O sections
class ServerParams(Params):
    host: str = "127.0.0.1"
    port: int = param(8000, 1, 65535, desc="HTTP port of the pit wall and REST API")
    viser_port: int = param(8080, 1, 65535, desc="port of the viser 3D view")
    token: str = Field("", description="bearer token for requests that change something (or FSD_TOKEN)")
    ws_rate_hz: float = param(20.0, 1.0, 100.0, "Hz", "telemetry WebSocket rate")
    default_track: str = Field("pacsim/FSG21.yaml", description="track for simulation, relative to tracks_dir")
    tracks_dir: str = Field("", description="folder of track files (empty: ../shared/tracks beside the repo)")
    overlay: str = Field("config/overlay.yaml", description="where saved parameter edits go")


class TelemetryParams(Params):
    enabled: bool = True
    host: str = "127.0.0.1"
    port: int = param(1883, 1, 65535)
    topic_prefix: str = "fsd"
    rate_hz: float = param(10.0, 0.1, 100.0, "Hz")
    reconnect_min_s: float = param(0.5, 0.05, 60.0, "s")
    reconnect_max_s: float = param(10.0, 0.1, 600.0, "s")


class RecordParams(Params):
    enabled: bool = False
    path: str = "runs/{stamp}.mcap"
    lidar_every: int = param(1, 1, 100, desc="record every n-th LiDAR scan")
    camera_every: int = param(0, 0, 100, desc="record every n-th camera frame as JPEG (0: none)")
    jpeg_quality: int = param(80, 1, 100)
    flush_interval_s: float = param(1.0, 0.05, 60.0, "s", "flush the log file at least this often")


def _sections() -> dict[str, tuple[str, type[BaseModel]]]:
    # imported here so that each stage's module owns its parameters
    from autonomy.control.params import ControlParams
    from autonomy.estimation.params import EstimationParams
    from autonomy.perception.params import PerceptionParams
    from autonomy.planning.params import PlanningParams
    from autonomy.safety.params import SafetyParams
    from autonomy.sim.params import SensorsParams, SimParams
    from autonomy.vehicle.params import CanParams, VehicleParams

    return {
        "vehicle": ("vehicle.yaml", VehicleParams),
        "sensors": ("sensors.yaml", SensorsParams),
        "sim": ("sim.yaml", SimParams),
        "perception": ("autonomy.yaml", PerceptionParams),
        "estimation": ("autonomy.yaml", EstimationParams),
        "planning": ("autonomy.yaml", PlanningParams),
        "control": ("autonomy.yaml", ControlParams),
        "safety": ("autonomy.yaml", SafetyParams),
        "server": ("server.yaml", ServerParams),
        "telemetry": ("server.yaml", TelemetryParams),
        "record": ("server.yaml", RecordParams),
        "can": ("server.yaml", CanParams),
    }


class Settings:
    """The whole settings tree: one validated model per section, plus the missions."""

    def __init__(self, sections: dict[str, BaseModel], missions: dict[Mission, BaseModel], sources: dict[str, str]):
        self._sections = sections
        self.missions = missions
        self.sources = sources  # section -> file it came from

    def __getattr__(self, name: str) -> Any:
        sections = self.__dict__.get("_sections", {})
        if name in sections:
            return sections[name]
        raise AttributeError(name)

    def mission(self, m: Mission) -> Any:
        from autonomy.planning.params import MissionParams

        return self.missions.get(m) or MissionParams()

    def section_names(self) -> list[str]:
        return list(self._sections)

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {k: v.model_dump(mode="json") for k, v in self._sections.items()}
        d["missions"] = {m.value: p.model_dump(mode="json") for m, p in self.missions.items()}
        return d

    def get(self, path: str) -> Any:
        node: Any = self.as_dict()
        for part in path.split("."):
            if not isinstance(node, dict) or part not in node:
                raise KeyError(f"no setting {path!r}")
            node = node[part]
        return node

    def updated(self, changes: dict[str, Any], only_tunable: bool = False) -> Settings:
        """A new Settings with ``changes`` ({"planning.max_speed_mps": 12.0, ...}) applied and validated.

        Raises ConfigError (naming each key and its allowed range) and leaves ``self`` untouched.
        """
        data = self.as_dict()
        errors: list[str] = []
        for path, value in changes.items():
            parts = path.split(".")
            node: dict[str, Any] | None = data
            for part in parts[:-1]:
                if not isinstance(node, dict) or part not in node:
                    node = None
                    break
                node = node[part]
            if not isinstance(node, dict) or parts[-1] not in node:
                errors.append(f"{path}: no such setting")
                continue
            if isinstance(node[parts[-1]], dict):
                errors.append(f"{path}: is a section, not a value")
                continue
            if only_tunable and not self.is_tunable(path):
                errors.append(f"{path}: not a live-tunable parameter")
                continue
            node[parts[-1]] = value
        if errors:
            raise ConfigError(errors)
        return Settings.from_dict(data, self.sources)

    def is_tunable(self, path: str) -> bool:
        info = field_info(self, path)
        return bool(info and info.get("tunable"))

    @staticmethod
    def from_dict(data: dict[str, Any], sources: dict[str, str] | None = None) -> Settings:
        from autonomy.planning.params import MissionParams

        sources = dict(sources or {})
        specs = _sections()
        sections: dict[str, BaseModel] = {}
        errors: list[str] = []
        for name, (fname, model) in specs.items():
            src = sources.setdefault(name, fname)
            raw = data.get(name, {}) or {}
            try:
                sections[name] = model.model_validate(raw)
            except ValidationError as exc:
                errors.extend(_format_errors(exc, src, name, model))
        unknown = set(data) - set(specs) - {"missions"}
        for k in sorted(unknown):
            errors.append(f"{sources.get(k, '?')}: {k}: unknown settings section")
        missions: dict[Mission, BaseModel] = {}
        for mname, raw in (data.get("missions") or {}).items():
            src = sources.get(f"missions.{mname}", f"missions/{mname}.yaml")
            try:
                m = Mission(mname)
            except ValueError:
                errors.append(f"{src}: unknown mission {mname!r} (one of {[x.value for x in Mission]})")
                continue
            try:
                missions[m] = MissionParams.model_validate(raw or {})
            except ValidationError as exc:
                errors.extend(_format_errors(exc, src, "", MissionParams))
        if errors:
            raise ConfigError(errors)
        return Settings(sections, missions, sources)


def field_info(settings_or_model: Any, path: str) -> dict[str, Any] | None:
    """Range, unit, description and tunability of the setting at ``path`` (None if unknown)."""
    parts = path.split(".")
    if isinstance(settings_or_model, Settings):
        if parts[0] == "missions":
            from autonomy.planning.params import MissionParams

            model: Any = MissionParams
            parts = parts[2:]
        else:
            if parts[0] not in settings_or_model.section_names():
                return None
            model = type(getattr(settings_or_model, parts[0]))
            parts = parts[1:]
    else:
        model = settings_or_model
    info = None
    for i, part in enumerate(parts):
        fields = getattr(model, "model_fields", None)
        if not fields or part not in fields:
            return None
        f = fields[part]
        if i < len(parts) - 1:
            model = f.annotation
            continue
        lo = hi = None
        for meta in f.metadata:
            lo = getattr(meta, "ge", lo) if getattr(meta, "ge", None) is not None else lo
            hi = getattr(meta, "le", hi) if getattr(meta, "le", None) is not None else hi
            lo = getattr(meta, "gt", lo) if getattr(meta, "gt", None) is not None else lo
            hi = getattr(meta, "lt", hi) if getattr(meta, "lt", None) is not None else hi
        extra = f.json_schema_extra if isinstance(f.json_schema_extra, dict) else {}
        info = {
            "min": lo,
            "max": hi,
            "unit": extra.get("unit", ""),
            "tunable": bool(extra.get("tunable", False)),
            "description": f.description or "",
            "type": getattr(f.annotation, "__name__", str(f.annotation)),
        }
    return info


def _format_errors(exc: ValidationError, src: str, section: str, model: type[BaseModel]) -> list[str]:
    out = []
    for err in exc.errors():
        key = ".".join(str(p) for p in err["loc"])
        full = f"{section}.{key}" if section else key
        info = field_info(model, key) if key else None
        rng = ""
        if info and (info["min"] is not None or info["max"] is not None):
            lo = "-inf" if info["min"] is None else info["min"]
            hi = "inf" if info["max"] is None else info["max"]
            unit = f" {info['unit']}" if info["unit"] else ""
            rng = f" (allowed range [{lo}, {hi}]{unit})"
        got = err.get("input")
        got_s = f", got {got!r}" if not isinstance(got, dict) else ""
        out.append(f"{src}: {full}: {err['msg']}{got_s}{rng}")
    return out


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        with open(path, encoding="utf-8") as fh:
            data = yaml.safe_load(fh)
    except yaml.YAMLError as exc:
        raise ConfigError([f"{path}: not valid YAML: {exc}"]) from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError([f"{path}: expected a mapping at the top level, got {type(data).__name__}"])
    return data


def load_settings(config_dir: str | Path | None = None, overlay: str | Path | None = None) -> Settings:
    """Load and validate every settings file under ``config_dir`` (default: the repo's ``config/``).

    ``overlay``, if given and present, is a YAML file of saved live edits ({section: {key: value}}) applied
    on top, through the same validation.
    """
    cdir = Path(config_dir) if config_dir is not None else CONFIG_DIR
    data: dict[str, Any] = {}
    sources: dict[str, str] = {}
    specs = _sections()
    for fname in sorted({f for f, _ in specs.values()}):
        path = cdir / fname
        if not path.exists():
            continue
        raw = _read_yaml(path)
        own = {name for name, (f, _) in specs.items() if f == fname}
        for key, value in raw.items():
            if fname == "vehicle.yaml" or fname == "sensors.yaml" or fname == "sim.yaml":
                # single-section files hold the section's keys at the top level
                section = next(iter(own))
                data.setdefault(section, {})[key] = value
                sources[section] = str(path)
                continue
            if key not in own:
                raise ConfigError([f"{path}: {key}: unknown section (expected one of {sorted(own)})"])
            data[key] = value
            sources[key] = str(path)
    mdir = cdir / "missions"
    if mdir.is_dir():
        data["missions"] = {}
        for mp in sorted(mdir.glob("*.yaml")):
            data["missions"][mp.stem] = _read_yaml(mp)
            sources[f"missions.{mp.stem}"] = str(mp)
    settings = Settings.from_dict(data, sources)
    if overlay is not None and Path(overlay).exists():
        changes = flatten(_read_yaml(Path(overlay)))
        try:
            settings = settings.updated(changes)
        except ConfigError as exc:
            raise ConfigError([f"{overlay}: {e}" for e in exc.errors]) from exc
    return settings


def flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"a": {"b": 1}} -> {"a.b": 1}."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def unflatten(d: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        node = out
        parts = k.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = copy.deepcopy(v)
    return out


def is_finite_number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(float(x))
