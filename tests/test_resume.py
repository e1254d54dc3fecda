"""Checkpoints and resuming of the experiments (experiments/checkpoint.py, configs/checkpoint/).

An interrupted run (Ctrl-C inside a tracker step, SIGINT, SIGKILL), resumed, gives the metrics.json of an
uninterrupted run bit for bit, except the wall-clock fields (``experiments.checkpoint.WALL_CLOCK_KEYS``:
wall_seconds, seconds_per_frame, simulation_or_cache_seconds), for the same thread count (``threads=1``).
The tiny run: translation, Total Velocity then isometric (its warm-start history is in the tracker state),
one spring-fairing pass (its rest lengths too), a few dozen steps of a ~100-vertex mesh.
"""
from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # experiments/ is a top-level package of the repo, not installed
    sys.path.insert(0, str(ROOT))

import torchsurf as ts  # noqa: E402
from experiments.checkpoint import CHECKPOINT_FILE, WALL_CLOCK_KEYS, load_checkpoint, strip_wall_clock  # noqa: E402
from experiments.run import RunInterrupted, interrupted_line, run_experiment  # noqa: E402

TINY = ["experiment=translation", "method=total_isometric", "fairing=spring", "fairing.iterations=1",
        "mesh.resolution=8", "threads=1", "progress=false", "render=false", "save_meshes=false"]
FAST = TINY + ["time.steps=8", "checkpoint.every=2"]   # in-process tests
CLI = TINY + ["time.steps=30", "checkpoint.every=3"]   # subprocess tests: long enough to be killed mid-run


def compose_cfg(overrides):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides))


@pytest.fixture(autouse=True)
def _restore_threads():
    n = torch.get_num_threads()  # the runs set threads=1 in this process
    yield
    torch.set_num_threads(n)


def comparable(metrics):
    """metrics.json less its wall-clock fields, and less the config (which says how it was run)."""
    assert set(WALL_CLOCK_KEYS) == {"wall_seconds", "seconds_per_frame", "simulation_or_cache_seconds"}
    return json.dumps(strip_wall_clock({k: v for k, v in metrics.items() if k != "config"}))  # keys in order too


def read(d: Path):
    return json.loads((d / "metrics.json").read_text())


def reference(tmp_path_factory, overrides, name):
    out = tmp_path_factory.mktemp(name)
    n = torch.get_num_threads()
    try:
        run_experiment(compose_cfg(overrides), out)
    finally:
        torch.set_num_threads(n)
    m = read(out)
    assert m["complete"] is True and not (out / CHECKPOINT_FILE).exists()  # a finished run removes it
    return m


@pytest.fixture(scope="module")
def fast_reference(tmp_path_factory):
    return reference(tmp_path_factory, FAST, "fast_ref")


@pytest.fixture(scope="module")
def cli_reference(tmp_path_factory):
    return reference(tmp_path_factory, CLI, "cli_ref")


def interrupt_at(monkeypatch, method: str, calls: int):
    """Ctrl-C (KeyboardInterrupt) inside the ``calls``-th velocity evaluation of ``method``'s tracker."""
    n = {"n": 0}
    original = ts.SurfaceTracker.guarded_velocity

    def patched(self, *args, **kwargs):
        n["n"] += self.method == method
        if n["n"] >= calls:
            raise KeyboardInterrupt
        return original(self, *args, **kwargs)

    monkeypatch.setattr(ts.SurfaceTracker, "guarded_velocity", patched)


@pytest.mark.parametrize("method, calls", [("total", 10), ("isometric", 14)], ids=["in_first", "in_second"])
def test_interrupted_run_resumes_to_the_uninterrupted_metrics(tmp_path, monkeypatch, fast_reference, method, calls):
    """Ctrl-C in the first method (RK4: 4 velocity evaluations a step, so after step 2) or the second one; the
    checkpoint written on Ctrl-C holds the last finished step; the same run in the same directory continues."""
    out = tmp_path / "run"
    interrupt_at(monkeypatch, method, calls)
    with pytest.raises(RunInterrupted) as exc:
        run_experiment(compose_cfg(FAST), out)
    monkeypatch.undo()
    step = (calls - 1) // 4
    assert exc.value.checkpoint == f"{method}, step {step}/8"
    partial = read(out)
    assert partial["complete"] is False and partial["methods"][method]["complete"] is False
    ck = torch.load(out / CHECKPOINT_FILE, weights_only=True)
    assert ck["unit"] == method and ck["state"]["step"] == step and ck["data"]["err"].shape[0] == step + 1
    assert (method == "isometric") == ("total" in ck["done"])
    if method == "isometric":  # the warm-start history of the global solve is in the tracker state
        assert len(ck["state"]["history"]) == 2
    else:  # and the spring fairing's rest lengths (isometric is not faired: fairing.off_for)
        assert ck["state"]["rest_lengths"] is not None
    assert {"torch", "numpy"} <= set(ck["rng"]) and json.loads(ck["metrics"])["methods"]
    assert not (out / (CHECKPOINT_FILE + ".tmp")).exists()
    resumed = run_experiment(compose_cfg(FAST), out)
    assert resumed["complete"] is True and not (out / CHECKPOINT_FILE).exists()
    assert comparable(read(out)) == comparable(fast_reference)


def test_lost_warm_start_history_would_show(tmp_path, monkeypatch, fast_reference):
    """The comparison can fail: resuming the isometric solve without its warm-start history changes the bits."""
    out = tmp_path / "run"
    interrupt_at(monkeypatch, "isometric", 14)
    with pytest.raises(RunInterrupted):
        run_experiment(compose_cfg(FAST), out)
    monkeypatch.undo()
    ck = torch.load(out / CHECKPOINT_FILE, weights_only=True)
    ck["state"]["history"] = []
    torch.save(ck, out / CHECKPOINT_FILE)
    run_experiment(compose_cfg(FAST), out)
    assert comparable(read(out)) != comparable(fast_reference)
    assert strip_wall_clock(read(out)["methods"]["total"]) == strip_wall_clock(fast_reference["methods"]["total"])


def test_periodic_checkpoints_and_every_zero(tmp_path, monkeypatch):
    """``checkpoint.every=2``: a checkpoint after steps 2, 4, 6 and at the end of every method (the last step is
    the method's end); ``every=0``: none at all, and the Ctrl-C line says so."""
    from experiments.checkpoint import Checkpointer

    written = []
    original = Checkpointer._write
    monkeypatch.setattr(Checkpointer, "_write", lambda self, *a: (written.append(a[-1]), original(self, *a)))
    run_experiment(compose_cfg(FAST), tmp_path / "every2")
    assert written == [f"{m}, step {k}/8" for m in ("total",) for k in (2, 4, 6)] + ["total done"] + [
        f"isometric, step {k}/8" for k in (2, 4, 6)] + ["isometric done"]
    monkeypatch.undo()
    interrupt_at(monkeypatch, "total", 6)  # inside step 2: step 1 finished
    with pytest.raises(RunInterrupted) as exc:
        run_experiment(compose_cfg(FAST + ["checkpoint.every=0"]), tmp_path / "off")
    assert exc.value.checkpoint is None and not (tmp_path / "off" / CHECKPOINT_FILE).exists()
    assert "no checkpoint yet" in interrupted_line(exc.value, FAST + ["checkpoint.every=0"])
    with pytest.raises(ValueError, match="checkpoint.every"):
        run_experiment(compose_cfg(FAST + ["checkpoint.every=-1"]), tmp_path / "bad")


def test_config_mismatch_finished_runs_and_resume_modes(tmp_path, monkeypatch, fast_reference, caplog):
    caplog.set_level("INFO", logger="experiments")  # as under Hydra's logging config
    out = tmp_path / "outputs" / "a"
    interrupt_at(monkeypatch, "total", 10)
    with pytest.raises(RunInterrupted):
        run_experiment(compose_cfg(FAST), out)
    monkeypatch.undo()
    with pytest.raises(ValueError, match="time.steps"):  # a checkpoint of another run is refused, not overwritten
        run_experiment(compose_cfg(FAST[:-2] + ["time.steps=9", "checkpoint.every=2"]), out)
    # resume=true from a fresh run dir: the newest matching checkpoint among the sibling run dirs
    run_experiment(compose_cfg(FAST + ["resume=true"]), tmp_path / "outputs" / "b")
    assert not (tmp_path / "outputs" / "b" / "metrics.json").exists()
    assert "resuming in" in (out / "run.log").read_text()  # the resumed run's log lines go on in its own dir
    assert comparable(read(out)) == comparable(fast_reference)
    with pytest.raises(ValueError, match="no checkpoint"):
        run_experiment(compose_cfg(FAST + ["resume=true"]), tmp_path / "outputs" / "c")
    # a finished run in the same directory is not run again (no tracker is built); resume=false runs it again
    built = {"n": 0}
    original = ts.SurfaceTracker.track

    def counting(self, *args, **kwargs):
        built["n"] += 1
        return original(self, *args, **kwargs)

    monkeypatch.setattr(ts.SurfaceTracker, "track", counting)
    again = run_experiment(compose_cfg(FAST), out)
    assert built["n"] == 0 and comparable(again) == comparable(fast_reference)
    run_experiment(compose_cfg(FAST + ["resume=false"]), out)
    assert built["n"] == 2 and comparable(read(out)) == comparable(fast_reference)


def test_a_swallowed_ctrl_c_still_stops_the_run(tmp_path, monkeypatch, fast_reference):
    """A real SIGINT whose KeyboardInterrupt is lost on its way up (as in a finaliser, where Python only prints
    "Exception ignored"): the latch stops the run at the next tracker step, as an interrupted run, and
    resuming gives the uninterrupted metrics."""
    n = {"n": 0}
    original = ts.SurfaceTracker.guarded_velocity

    def patched(self, *args, **kwargs):
        n["n"] += self.method == "total"
        if n["n"] == 10:
            try:
                signal.raise_signal(signal.SIGINT)
            except KeyboardInterrupt:
                pass  # swallowed
        return original(self, *args, **kwargs)

    monkeypatch.setattr(ts.SurfaceTracker, "guarded_velocity", patched)
    out = tmp_path / "run"
    with pytest.raises(RunInterrupted) as exc:
        run_experiment(compose_cfg(FAST), out)
    monkeypatch.undo()
    assert exc.value.checkpoint == "total, step 2/8"  # the step in which it arrived finished, the next did not
    assert read(out)["complete"] is False
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # the handler is put back
    assert run_experiment(compose_cfg(FAST), out)["complete"] is True
    assert comparable(read(out)) == comparable(fast_reference)


def test_interrupted_line_says_how_to_resume(tmp_path):
    exc = RunInterrupted("translation: total, step 3/30 (t = 0.1)", tmp_path / "run dir", "total, step 3/30", 3)
    line = interrupted_line(exc, ["experiment=translation", "resume=false", "hydra.run.dir=old"])
    assert line.startswith("interrupted at translation: total, step 3/30 (t = 0.1); partial metrics")
    cmd = shlex.split(line.split("; resume with: ", 1)[1])
    assert cmd == ["python", "-m", "experiments.run", "experiment=translation", f"hydra.run.dir={tmp_path / 'run dir'}"]
    sweep = tmp_path / "multirun" / "x"
    line = interrupted_line(exc, ["-m", "experiment=fairing_sweep", "fairing.iterations=0,1"], sweep_dir=sweep)
    assert shlex.split(line.split("; resume with: ", 1)[1])[3:] == [
        "-m", "experiment=fairing_sweep", "fairing.iterations=0,1", f"hydra.sweep.dir={sweep}"]


def test_checkpoint_loads_weights_only(tmp_path, monkeypatch):
    interrupt_at(monkeypatch, "total", 10)
    with pytest.raises(RunInterrupted):
        run_experiment(compose_cfg(FAST), tmp_path)
    ck = load_checkpoint(tmp_path / CHECKPOINT_FILE)
    state = ck["state"]
    assert {"vertices", "faces", "attributes", "rest_lengths", "history", "info", "step"} <= set(state)
    assert state["vertices"].dtype == torch.float64 and state["vertices"].shape[1] == 3
    assert ck["config"] and ck["torch_threads"] == 1


# ------------------------------------------------------------------------- the command line, killed
def _start(run_dir: Path, *extra):
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "experiments.run", *CLI, f"hydra.run.dir={run_dir}", *extra]
    return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_checkpoint(proc, path: Path, ready, timeout: float = 240.0):
    """Poll (every 20 ms) until ``path`` holds a checkpoint for which ``ready(ck)``; the run must still go on."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if path.exists():
            ck = torch.load(path, weights_only=True)  # replaced atomically: never half a file
            if ready(ck):
                return ck
        time.sleep(0.02)
    out, err = proc.communicate(timeout=60) if proc.poll() is not None else ("", "")
    pytest.fail(f"no checkpoint in time (exit {proc.returncode}): {err[-2000:]}")


def _rerun(args, cwd=ROOT):
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    res = subprocess.run([sys.executable, "-m", "experiments.run", *args], cwd=cwd, env=env, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    return res


@pytest.mark.slow
def test_cli_sigint_then_the_printed_command_resumes(tmp_path, cli_reference):
    """SIGINT after the first checkpoint is on disk: exit 130, one line saying where it stopped and how to
    resume, no traceback; that command finishes the run with the uninterrupted metrics."""
    proc = _start(tmp_path)
    _wait_for_checkpoint(proc, tmp_path / CHECKPOINT_FILE, lambda ck: True)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("interrupted at translation: total, step"), err
    assert read(tmp_path)["complete"] is False
    command = lines[0].split("resume with: ", 1)[1]
    args = shlex.split(command)
    assert args[:3] == ["python", "-m", "experiments.run"] and f"hydra.run.dir={tmp_path}" in args
    res = _rerun(args[3:])
    assert "resuming in" in res.stderr + res.stdout
    assert comparable(read(tmp_path)) == comparable(cli_reference)
    assert not (tmp_path / CHECKPOINT_FILE).exists()


@pytest.mark.slow
def test_cli_sigkill_then_rerun_resumes(tmp_path, cli_reference):
    """SIGKILL once the checkpoint says the first method is done and the second is under way: nothing but the
    checkpoint (and run.log) survives; the same command continues from it to the uninterrupted metrics."""
    proc = _start(tmp_path)
    ck = _wait_for_checkpoint(proc, tmp_path / CHECKPOINT_FILE,
                              lambda ck: ck["unit"] == "isometric" and "total" in ck["done"])
    proc.kill()
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL and not (tmp_path / "metrics.json").exists()
    assert 0 < ck["state"]["step"] < 30
    _rerun([*CLI, f"hydra.run.dir={tmp_path}"])
    assert comparable(read(tmp_path)) == comparable(cli_reference)
