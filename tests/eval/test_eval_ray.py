"""The Ray backend on a local two-CPU instance gives the same rows and traces as the local process pool, and
records failing, hanging and crashing runs the same way. Skipped when Ray is not installed."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from autonomy.config import load_settings
from autonomy.eval.backends import LocalBackend, RayBackend
from autonomy.eval.runner import evaluate, plan_runs, resolve_tracks, sweep_points, validate_sweep
from autonomy.msgs import Mission

ray = pytest.importorskip("ray")
# the injected run functions of the runner tests (importable by the local workers under this name, as the
# tests run from the repository root)
fakes = importlib.import_module("tests.eval.test_eval_runner")

VOLATILE = {"eval_wall_s"}


@pytest.mark.slow
def test_cli_ray_backend_starts_its_own_instance(tmp_path: Path) -> None:
    """``fsd eval --backend ray`` (no address): the backend starts Ray with the package shipped, then stops it."""
    import argparse
    import json

    from autonomy.eval.cli import run_eval

    assert not ray.is_initialized()
    ray.cloudpickle.register_pickle_by_value(sys.modules[fakes.__name__])
    try:
        args = argparse.Namespace(tracks=[str(fakes.ACCEL)], missions=None, seeds=2, perception="ideal",
                                  out=str(tmp_path / "ev"), jobs=2, compare=None, threshold=0.05, backend="ray",
                                  address=None, sweep=None, config=None)
        assert run_eval(args, run_fn=fakes.fake_run_failing_seed) == 1
    finally:
        ray.cloudpickle.unregister_pickle_by_value(sys.modules[fakes.__name__])
    assert not ray.is_initialized()
    rows = json.loads((tmp_path / "ev" / "results.json").read_text())
    assert [(r["mission"], r["seed"], r["ok"]) for r in rows] == [("acceleration", 0, True), ("acceleration", 1, False)]
    assert (tmp_path / "ev" / rows[0]["trace_file"]).is_file()
    assert (tmp_path / "ev" / "plots" / f"{rows[0]['run_id']}_map.png").is_file()


@pytest.fixture(scope="module")
def local_ray() -> Iterator[None]:
    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR")
    # the fake run functions live in a test module the workers cannot import: ship them by value
    ray.cloudpickle.register_pickle_by_value(sys.modules[fakes.__name__])
    try:
        yield
    finally:
        ray.cloudpickle.unregister_pickle_by_value(sys.modules[fakes.__name__])
        ray.shutdown()


def _plan(seeds: list[int]) -> tuple[Any, Any, Any]:
    settings = load_settings()
    variants = validate_sweep(settings, sweep_points({"control.pure_pursuit.lookahead_gain_s": [0.3, 0.5]}))
    tracks = resolve_tracks([fakes.SMALL])
    return plan_runs(tracks, [Mission.AUTOCROSS], seeds, "ideal", variants), variants, tracks


@pytest.mark.slow
def test_ray_matches_local(local_ray: None, tmp_path: Path) -> None:
    specs, variants, tracks = _plan([0, 13])
    ray_rows = evaluate(specs, variants, tracks, tmp_path / "ray", RayBackend(), run_fn=fakes.fake_run,
                        timeout_s=120.0)
    local_rows = evaluate(specs, variants, tracks, tmp_path / "local", LocalBackend(2), run_fn=fakes.fake_run,
                          timeout_s=120.0)
    assert len(ray_rows) == len(local_rows) == 4
    for a, b in zip(ray_rows, local_rows, strict=True):
        assert {k: v for k, v in a.items() if k not in VOLATILE} == {k: v for k, v in b.items() if k not in VOLATILE}
        if a["ok"]:
            assert (tmp_path / "ray" / a["trace_file"]).read_text() == (tmp_path / "local" / b["trace_file"]).read_text()
    assert [r["ok"] for r in ray_rows] == [True, True, False, False]  # seed 13 raises at both sweep points
    assert "planner blew up" in ray_rows[2]["error"]
    v0, v1 = ray_rows[0]["best_lap_s"], ray_rows[1]["best_lap_s"]
    assert v0 / v1 == pytest.approx((6.0 + 10.0 * 0.5) / (6.0 + 10.0 * 0.3), rel=2e-3)


@pytest.mark.slow
def test_ray_timeout_and_crash(local_ray: None, tmp_path: Path) -> None:
    specs, variants, tracks = _plan([14, 15, 1])
    specs = [s for s in specs if s.variant == 0]
    # the hang is stopped in its worker by the run's own alarm after 2 s; the backend's force-cancel (its
    # budget counts from submission, so it includes a new worker's start-up, which takes more than 5 s on a
    # loaded machine) keeps its default grace
    rows = evaluate(specs, variants, tracks, tmp_path, RayBackend(), run_fn=fakes.fake_run, timeout_s=2.0)
    assert [r["status"] for r in rows] == ["timeout", "crashed", "finished"]
    assert rows[2]["cones_hit"] == 1 and (tmp_path / rows[2]["trace_file"]).is_file()
