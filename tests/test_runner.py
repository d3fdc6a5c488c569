"""The stage runner: fingerprints, skipping, --force, --dry-run, failures, locks, kill -9 resume."""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import counting_stage
import pytest

from common.files import file_sha256
from pipelines import cache, code, runner, staleness
from pipelines.config import Config, load_config
from pipelines.errors import StageError
from pipelines.runner import Stage, StageRegistry, plan_stage, run_stage
from pipelines.stages import STAGES

COUNTING_SCRIPT = Path(__file__).with_name("counting_stage.py")


def smoke(tmp_path: Path, *overrides: str) -> Config:
    return load_config("smoke", overrides=[f"run_root={tmp_path / 'runs'}", *overrides])


def fingerprints(cfg: Config, name: str = "datagen") -> dict[str, str]:
    return {p.name: p.fingerprint for p in plan_stage(STAGES, cfg, name)}


def read_lock(run_dir: Path) -> dict:
    return json.loads((run_dir / "lock.json").read_text())


class Counter:
    """A stage entry that counts its calls and writes one output file."""

    def __init__(self, fail_times: int = 0):
        self.calls: list[runner.StageContext] = []
        self.fail_times = fail_times

    def __call__(self, ctx: runner.StageContext) -> None:
        self.calls.append(ctx)
        (ctx.run_dir / f"out_{len(self.calls)}.txt").write_text(f"seed {ctx.config.seed}\n")
        if len(self.calls) <= self.fail_times:
            raise RuntimeError(f"boom {len(self.calls)}")


def noop(ctx: runner.StageContext) -> None:
    pass


def one_stage(entry) -> StageRegistry:
    return StageRegistry(
        [Stage(name="count", description="test", entry=entry, config_keys=("seed",))]
    )


# --------------------------------------------------------------------------- fingerprints


def test_plan_is_upstream_first_and_missing(tmp_path):
    plan = plan_stage(STAGES, smoke(tmp_path), "datagen")
    assert [p.name for p in plan] == ["objects", "datagen"]
    assert [p.state for p in plan] == ["missing", "missing"]
    assert plan[1].upstream == {"objects": plan[0].fingerprint}
    runs = tmp_path / "runs"
    assert plan[1].run_dir == runs / "datagen" / plan[1].fingerprint[:16]
    assert not runs.exists()  # planning writes nothing


def test_plan_is_stable(tmp_path):
    assert fingerprints(smoke(tmp_path)) == fingerprints(smoke(tmp_path))


@pytest.mark.parametrize(
    "override", ["datagen.scenes=21", "seed=1", "datagen.image_size=128", "datagen.write_rgb=true"]
)
def test_datagen_config_changes_its_fingerprint_only(tmp_path, override):
    base = fingerprints(smoke(tmp_path))
    changed = fingerprints(smoke(tmp_path, override))
    assert changed["datagen"] != base["datagen"]
    assert changed["objects"] == base["objects"]  # an unrelated section


def test_upstream_change_changes_downstream_fingerprint(tmp_path):
    base = fingerprints(smoke(tmp_path))
    changed = fingerprints(smoke(tmp_path, "objects.coacd_threshold=0.2"))
    assert changed["objects"] != base["objects"]
    assert changed["datagen"] != base["datagen"]


def test_datagen_object_set_selects_upstream_objects_run(tmp_path):
    base = plan_stage(STAGES, smoke(tmp_path), "datagen")
    blocks = plan_stage(STAGES, smoke(tmp_path, "datagen.objects=blocks"), "datagen")
    assert base[0].config.objects.set == "parts"
    assert blocks[0].config.objects.set == "blocks"
    assert blocks[0].fingerprint != base[0].fingerprint
    assert blocks[1].upstream == {"objects": blocks[0].fingerprint}


def test_run_root_is_not_fingerprinted(tmp_path):
    a = fingerprints(smoke(tmp_path))
    b = fingerprints(dataclasses.replace(smoke(tmp_path), run_root=str(tmp_path / "other")))
    assert a == b


def test_code_version_change_changes_fingerprint(tmp_path, monkeypatch):
    base = fingerprints(smoke(tmp_path))
    real = code.code_version

    def edited(entry: str) -> dict[str, str]:
        return {**real(entry), "datagen.physics": "0" * 64}

    monkeypatch.setattr(code, "code_version", edited)
    changed = fingerprints(smoke(tmp_path))
    assert changed["objects"] != base["objects"]
    assert changed["datagen"] != base["datagen"]


def with_versions(monkeypatch, **versions: str) -> None:
    """Pretend other versions of some distributions are installed (names with '_' for '-')."""
    import importlib.metadata

    real = importlib.metadata.version
    fake = {name.replace("_", "-"): v for name, v in versions.items()}
    monkeypatch.setattr(importlib.metadata, "version", lambda name: fake.get(name) or real(name))


def test_package_upgrades_change_the_fingerprints_of_the_stages_they_shape(tmp_path, monkeypatch):
    base = fingerprints(smoke(tmp_path), "train-maskrg")
    with_versions(monkeypatch, manifold3d="99.0.0")
    geometry = fingerprints(smoke(tmp_path), "train-maskrg")
    # The decomposition changes, and with it everything downstream.
    assert all(geometry[name] != base[name] for name in base)
    monkeypatch.undo()
    with_versions(monkeypatch, torch="99.0.0")
    learning = fingerprints(smoke(tmp_path), "train-maskrg")
    assert learning["objects"] == base["objects"] and learning["datagen"] == base["datagen"]
    assert learning["train-maskrg"] != base["train-maskrg"]


def test_the_lock_records_package_versions_and_status_says_why_a_run_is_stale(
    tmp_path, monkeypatch
):
    import importlib.metadata

    registry = StageRegistry(
        [
            Stage(
                "count",
                "test",
                entry=Counter(),
                config_keys=("seed",),
                packages=("numpy", "no-such-dist"),
            )
        ]
    )
    cfg = counting_stage.config_for(tmp_path / "runs")
    first = run_stage(registry, cfg, "count", echo=lambda line: None)[0]
    lock = read_lock(first.run_dir)
    numpy_version = importlib.metadata.version("numpy")
    assert lock["packages"] == {"numpy": numpy_version, "no-such-dist": "not installed"}
    assert staleness.stale_reasons(plan_stage(registry, cfg, "count")[0]) is None

    with_versions(monkeypatch, numpy="99.0.0")
    planned = plan_stage(registry, cfg, "count")[0]
    assert planned.state == "missing" and planned.run_dir != first.run_dir
    latest, reasons = staleness.stale_reasons(planned)
    assert latest == first.run_dir
    assert reasons == [f"numpy {numpy_version} -> 99.0.0"]
    # A config change is named the same way, with the key.
    other = plan_stage(registry, dataclasses.replace(cfg, seed=5), "count")[0]
    assert staleness.stale_reasons(other)[1] == [f"numpy {numpy_version} -> 99.0.0", "seed 0 -> 5"]


def test_status_names_the_upgrade_that_made_a_run_stale(tmp_path, monkeypatch, capsys):
    from pipelines import cli

    args = ["--preset", "smoke", "--set", f"run_root={tmp_path / 'runs'}"]
    objects = plan_stage(STAGES, smoke(tmp_path), "objects")[0]
    objects.run_dir.mkdir(parents=True)
    runner._write_lock(objects, status="complete", ended_at="2026-01-01T00:00:00+00:00")
    with_versions(monkeypatch, manifold3d="99.0.0")
    assert cli.main(["status", *args]) == 0
    out = capsys.readouterr().out
    version = objects.packages["manifold3d"]
    assert (
        f"stale: the latest complete run {objects.run_dir} differs in: manifold3d {version} -> 99.0.0"
        in out
    )


def test_fingerprint_covers_each_part():
    args = dict(stage="s", config={"a": 1}, upstream={"u": "f"}, code={"p": {"v": "1"}})
    base = cache.fingerprint(**args)
    assert cache.fingerprint(**{**args, "stage": "t"}) != base
    assert cache.fingerprint(**{**args, "config": {"a": 2}}) != base
    assert cache.fingerprint(**{**args, "upstream": {"u": "g"}}) != base
    assert cache.fingerprint(**{**args, "code": {"p": {"v": "2"}}}) != base
    assert cache.fingerprint(**{**args, "code": {}}) != base
    assert cache.fingerprint(**args, inputs={"mesh.obj": "abc"}) != base
    assert cache.fingerprint(**args, inputs={}) == base
    assert cache.fingerprint(**args, packages={"mujoco": "4.1.0"}) != base
    assert cache.fingerprint(**args, packages={}) == base


def test_fingerprint_ignores_key_order():
    a = {"scenes": 3, "nested": {"x": 1, "y": [1, 2]}, "seed": 0}
    b = {"seed": 0, "nested": {"y": [1, 2], "x": 1}, "scenes": 3}
    assert list(a) != list(b)
    assert cache.canonical_json(a) == cache.canonical_json(b)
    assert cache.fingerprint("s", a, {"u1": "1", "u2": "2"}, {}) == cache.fingerprint(
        "s", b, {"u2": "2", "u1": "1"}, {}
    )
    # ... but list order is data.
    assert cache.canonical_json({"y": [1, 2]}) != cache.canonical_json({"y": [2, 1]})


def probe_package(tmp_path: Path, monkeypatch) -> Path:
    """A toolkit-like package: an entry module, what it imports (at the top, lazily, through a
    helper function it calls) and modules it never reaches."""
    pkg = tmp_path / "src" / "probe_pkg"
    pkg.mkdir(parents=True)
    files = {
        "__init__.py": "",
        "entry.py": (
            "from probe_pkg import top\n\n"
            "def run(ctx):\n    from probe_pkg.lazy import f\n    helper()\n\n"
            "def helper():\n    import probe_pkg.helped\n\n"
            "def other_stage(ctx):\n    from probe_pkg import elsewhere\n"
        ),
        "top.py": "import json\nfrom .relative import X\n",
        "relative.py": "X = 1\n",
        "lazy.py": "def f():\n    from probe_pkg.deep import g\n",
        "deep.py": "def g():\n    return 1\n",
        "helped.py": "",
        "elsewhere.py": "",
        "unused.py": "",
    }
    for name, text in files.items():
        (pkg / name).write_text(text)
    monkeypatch.syspath_prepend(str(tmp_path / "src"))
    monkeypatch.setattr(code, "TOOLKIT_PACKAGES", (*code.TOOLKIT_PACKAGES, "probe_pkg"))
    return pkg


def test_a_stage_code_is_its_entry_and_every_module_it_imports(tmp_path, monkeypatch):
    probe_package(tmp_path, monkeypatch)
    modules = code.entry_closure("probe_pkg.entry:run")
    reached = ("__init__", "entry", "top", "relative", "lazy", "deep", "helped")
    assert modules == sorted("probe_pkg" + ("" if m == "__init__" else f".{m}") for m in reached)
    # Another function of the entry module and modules nobody imports are not its code.
    assert code.entry_closure("probe_pkg.entry:other_stage") == sorted(
        [
            "probe_pkg",
            "probe_pkg.entry",
            "probe_pkg.top",
            "probe_pkg.relative",
            "probe_pkg.elsewhere",
        ]
    )
    with pytest.raises(StageError, match="names no top-level function"):
        code.entry_closure("probe_pkg.entry:missing")


def test_editing_a_module_the_stage_runs_changes_its_fingerprint_and_no_other(
    tmp_path, monkeypatch
):
    pkg = probe_package(tmp_path, monkeypatch)
    registry = StageRegistry([Stage(name="probe", description="test", entry="probe_pkg.entry:run")])
    cfg = Config(run_root=str(tmp_path / "runs"))

    def planned():
        return plan_stage(registry, cfg, "probe")[0]

    first = planned()
    assert first.code["probe_pkg.deep"] == file_sha256(pkg / "deep.py")
    (pkg / "unused.py").write_text("VALUE = 2\n")
    (pkg / "elsewhere.py").write_text("VALUE = 2\n")
    assert planned().fingerprint == first.fingerprint
    (pkg / "deep.py").write_text("def g():\n    return 2\n")  # read afresh: no stale cache
    assert planned().fingerprint != first.fingerprint


# --------------------------------------------------------------------------- registry errors


def test_unknown_stage_lists_stages(tmp_path):
    with pytest.raises(StageError) as info:
        STAGES["datagn"]
    msg = str(info.value)
    assert "unknown stage 'datagn'" in msg
    assert "Stages: datagen," in msg  # closest first
    for stage in STAGES:
        assert stage.name in msg
    with pytest.raises(StageError, match="unknown stage"):
        run_stage(STAGES, smoke(tmp_path), "nope", echo=lambda line: None)


def test_a_stage_needs_an_entry():
    with pytest.raises(ValueError, match="has no entry"):
        Stage("future", "a stage without code")


def test_registry_rejects_duplicates_and_unknown_upstream():
    with pytest.raises(ValueError, match="twice"):
        StageRegistry([Stage("a", "x", entry=noop), Stage("a", "y", entry=noop)])
    with pytest.raises(ValueError, match="unknown or later upstream"):
        StageRegistry([Stage("a", "x", upstream=("b",), entry=noop), Stage("b", "y", entry=noop)])


# --------------------------------------------------------------------------- running


def test_second_run_is_skipped(tmp_path):
    entry = Counter()
    registry, cfg = one_stage(entry), counting_stage.config_for(tmp_path / "runs")
    lines: list[str] = []
    plan = run_stage(registry, cfg, "count", echo=lines.append)
    assert len(entry.calls) == 1
    assert plan[0].state == "missing"
    assert lines == [f"run count -> {plan[0].run_dir}"]
    lock = read_lock(plan[0].run_dir)
    assert (lock["status"], lock["attempts"], lock["config"]) == ("complete", 1, {"seed": 0})
    assert lock["fingerprint"] == plan[0].fingerprint

    lines.clear()
    again = run_stage(registry, cfg, "count", echo=lines.append)
    assert len(entry.calls) == 1
    assert again[0].state == "complete"
    assert len(lines) == 1 and lines[0].startswith("skip count: complete")
    # Another seed is another run, in another folder.
    other = run_stage(registry, dataclasses.replace(cfg, seed=1), "count", echo=lines.append)
    assert len(entry.calls) == 2
    assert other[0].run_dir != plan[0].run_dir


def test_skip_line_goes_to_stdout_by_default(tmp_path, capsys):
    registry, cfg = one_stage(Counter()), counting_stage.config_for(tmp_path / "runs")
    run_stage(registry, cfg, "count")
    run_stage(registry, cfg, "count")
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("run count")
    assert out[1].startswith("skip count: complete")


def test_force_reruns_and_clears_old_outputs(tmp_path):
    entry = Counter()
    registry, cfg = one_stage(entry), counting_stage.config_for(tmp_path / "runs")
    run_dir = run_stage(registry, cfg, "count", echo=lambda line: None)[0].run_dir
    (run_dir / "stale.txt").write_text("old")
    (run_dir / "stale_dir").mkdir()
    lines: list[str] = []
    run_stage(registry, cfg, "count", force=True, echo=lines.append)
    assert len(entry.calls) == 2
    assert lines == [f"rerun (--force) count -> {run_dir}"]
    assert entry.calls[1].run_dir == run_dir
    assert not (run_dir / "stale.txt").exists()
    assert not (run_dir / "stale_dir").exists()
    assert not (run_dir / "out_1.txt").exists()
    assert (run_dir / "out_2.txt").exists()
    lock = read_lock(run_dir)
    assert (lock["status"], lock["attempts"]) == ("complete", 1)


def test_dry_run_calls_and_writes_nothing(tmp_path):
    entry = Counter()
    registry, cfg = one_stage(entry), counting_stage.config_for(tmp_path / "runs")
    lines: list[str] = []
    plan = run_stage(registry, cfg, "count", dry_run=True, echo=lines.append)
    assert entry.calls == []
    assert lines == [f"would run count -> {plan[0].run_dir}"]
    assert not (tmp_path / "runs").exists()


def test_failed_stage_resumes_in_same_folder(tmp_path, caplog):
    caplog.set_level(logging.INFO)  # as the CLI sets it; the run's log.txt records INFO lines
    entry = Counter(fail_times=1)
    registry, cfg = one_stage(entry), counting_stage.config_for(tmp_path / "runs")
    with pytest.raises(RuntimeError, match="boom 1"):
        run_stage(registry, cfg, "count", echo=lambda line: None)
    run_dir = entry.calls[0].run_dir
    lock = read_lock(run_dir)
    assert (lock["status"], lock["attempts"]) == ("failed", 1)
    assert "RuntimeError: boom 1" in lock["error"]
    assert plan_stage(registry, cfg, "count")[0].state == "failed"

    lines: list[str] = []
    run_stage(registry, cfg, "count", echo=lines.append)
    assert lines == [f"resume count -> {run_dir}"]
    assert len(entry.calls) == 2
    assert entry.calls[1].run_dir == run_dir
    assert (run_dir / "out_1.txt").exists()  # the first attempt's work is kept for resuming
    lock = read_lock(run_dir)
    assert (lock["status"], lock["attempts"]) == ("complete", 2)
    assert "error" not in lock
    assert "resuming count" in (run_dir / "log.txt").read_text()


def test_interrupted_stage_is_recorded_and_resumed(tmp_path):
    calls: list[int] = []

    def entry(ctx):
        calls.append(1)
        if len(calls) == 1:
            raise KeyboardInterrupt

    registry, cfg = one_stage(entry), counting_stage.config_for(tmp_path / "runs")
    with pytest.raises(KeyboardInterrupt):
        run_stage(registry, cfg, "count", echo=lambda line: None)
    plan = plan_stage(registry, cfg, "count")
    assert plan[0].state == "interrupted"
    run_stage(registry, cfg, "count", echo=lambda line: None)
    assert read_lock(plan[0].run_dir)["attempts"] == 2


def test_upstream_folder_is_passed_to_downstream(tmp_path):
    seen: dict[str, dict[str, Path]] = {}

    def up(ctx):
        (ctx.run_dir / "result.txt").write_text("from up")

    def down(ctx):
        seen["upstream"] = dict(ctx.upstream)
        seen["text"] = (ctx.upstream["up"] / "result.txt").read_text()

    registry = StageRegistry(
        [
            Stage("up", "first", entry=up, config_keys=("seed",)),
            Stage("down", "second", upstream=("up",), entry=down),
        ]
    )
    cfg = counting_stage.config_for(tmp_path / "runs")
    lines: list[str] = []
    plan = run_stage(registry, cfg, "down", echo=lines.append)
    assert [p.name for p in plan] == ["up", "down"]
    assert seen == {"upstream": {"up": plan[0].run_dir}, "text": "from up"}
    assert [line.split()[:2] for line in lines] == [["run", "up"], ["run", "down"]]
    # Forcing the downstream stage reuses the complete upstream run.
    lines.clear()
    run_stage(registry, cfg, "down", force=True, echo=lines.append)
    assert lines[0].startswith("skip up: complete")
    assert lines[1].startswith("rerun (--force) down")
    assert seen["upstream"] == {"up": plan[0].run_dir}


def test_each_stage_gets_the_upstream_run_of_its_own_fingerprint(tmp_path):
    # "up" is planned twice: once for "mid" (seed + 100) and once for "down" itself. Visiting
    # down's upstream in order (up, mid) plans up(seed) first and up(seed + 100) last, so a
    # runner that kept one folder per stage name would hand down the wrong run.
    seen: dict[str, str] = {}

    def up(ctx):
        (ctx.run_dir / "seed.txt").write_text(str(ctx.config.seed))

    def record(name):
        def entry(ctx):
            seen[name] = (ctx.upstream["up"] / "seed.txt").read_text()

        return entry

    registry = StageRegistry(
        [
            Stage("up", "first", entry=up, config_keys=("seed",)),
            Stage(
                "mid",
                "reads up at another seed",
                upstream=("up",),
                entry=record("mid"),
                upstream_config=lambda cfg: dataclasses.replace(cfg, seed=cfg.seed + 100),
            ),
            Stage("down", "reads up and mid", upstream=("up", "mid"), entry=record("down")),
        ]
    )
    plan = run_stage(registry, counting_stage.config_for(tmp_path / "runs"), "down", echo=print)
    assert [p.name for p in plan] == ["up", "up", "mid", "down"]
    assert seen == {"mid": "100", "down": "0"}


def test_config_dependent_upstream_runs_are_built_recorded_and_passed(tmp_path):
    # A stage whose upstream depends on its config (eval-pushdqn: one `objects` run per object
    # set of the heaps) declares it; the runner plans, builds and records those runs.
    seen: dict[str, str] = {}

    def leaf(ctx):
        (ctx.run_dir / "seed.txt").write_text(str(ctx.config.seed))

    def top(ctx):
        seen.update({name: (d / "seed.txt").read_text() for name, d in ctx.upstream.items()})

    def leaves(cfg):
        return {f"leaf:{k}": ("leaf", dataclasses.replace(cfg, seed=cfg.seed + k)) for k in (1, 2)}

    registry = StageRegistry(
        [
            Stage("leaf", "one per variant", entry=leaf, config_keys=("seed",)),
            Stage("top", "reads every variant", entry=top, config_upstream=leaves),
        ]
    )
    cfg = counting_stage.config_for(tmp_path / "runs")
    lines: list[str] = []
    plan = run_stage(registry, cfg, "top", echo=lines.append)
    assert [p.name for p in plan] == ["leaf", "leaf", "top"]
    assert seen == {"leaf:1": "1", "leaf:2": "2"}
    lock = read_lock(plan[-1].run_dir)
    assert lock["upstream"] == {"leaf:1": plan[0].fingerprint, "leaf:2": plan[1].fingerprint}
    lines.clear()
    run_stage(registry, cfg, "top", echo=lines.append)
    assert all(line.startswith("skip") for line in lines) and len(lines) == 3
    other = plan_stage(registry, dataclasses.replace(cfg, seed=5), "top")
    assert other[-1].fingerprint != plan[-1].fingerprint  # its upstream runs changed


def test_a_plan_with_two_object_sets_keeps_both(tmp_path):
    cfg = smoke(tmp_path, "datagen.objects=blocks", "pushdqn.objects=parts")
    plan = plan_stage(STAGES, cfg, "train-pushdqn")
    objects = {p.config.objects.set: p.fingerprint for p in plan if p.name == "objects"}
    assert set(objects) == {"blocks", "parts"}
    by_name = {p.name: p for p in plan}
    assert by_name["train-pushdqn"].upstream["objects"] == objects["parts"]
    datagen = next(p for p in plan if p.name == "datagen")
    assert datagen.upstream["objects"] == objects["blocks"]


def test_upstream_change_reruns_downstream(tmp_path):
    calls: list[str] = []
    registry = StageRegistry(
        [
            Stage("up", "first", entry=lambda ctx: calls.append("up"), config_keys=("seed",)),
            Stage("down", "second", upstream=("up",), entry=lambda ctx: calls.append("down")),
        ]
    )
    cfg = counting_stage.config_for(tmp_path / "runs")
    run_stage(registry, cfg, "down", echo=lambda line: None)
    run_stage(registry, cfg, "down", echo=lambda line: None)
    assert calls == ["up", "down"]
    run_stage(registry, dataclasses.replace(cfg, seed=3), "down", echo=lambda line: None)
    assert calls == ["up", "down", "up", "down"]


# --------------------------------------------------------------------------- locks


def test_exclusive_run_refuses_a_second_holder(tmp_path):
    run_dir = tmp_path / "run"
    with cache.exclusive_run(run_dir, "count"):
        # flock locks belong to the open file description: a second open() in the same
        # process conflicts with the first, as another process's would.
        with pytest.raises(StageError, match="already running"):
            with cache.exclusive_run(run_dir, "count"):
                pass
    with cache.exclusive_run(run_dir, "count"):  # released on exit
        pass


def test_run_while_locked_raises_and_calls_nothing(tmp_path):
    entry = Counter()
    registry, cfg = one_stage(entry), counting_stage.config_for(tmp_path / "runs")
    run_dir = plan_stage(registry, cfg, "count")[0].run_dir
    with cache.exclusive_run(run_dir, "count"):
        with pytest.raises(StageError, match="'count' is already running"):
            run_stage(registry, cfg, "count", echo=lambda line: None)
    assert entry.calls == []
    assert not (run_dir / "lock.json").exists()


def test_exclusive_run_across_processes(tmp_path):
    run_dir = tmp_path / "run"
    holder = (
        "import sys, time; from pathlib import Path; from pipelines import cache\n"
        "with cache.exclusive_run(Path(sys.argv[1]), 'count'):\n"
        "    print('held', flush=True); time.sleep(60)\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", holder, str(run_dir)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout.readline().strip() == "held"
        with pytest.raises(StageError, match="already running"):
            with cache.exclusive_run(run_dir, "count"):
                pass
    finally:
        proc.kill()
        proc.wait()
    with cache.exclusive_run(run_dir, "count"):  # the kernel released the dead holder's lock
        pass


def test_running_lock_without_a_live_holder_is_partial(tmp_path):
    """'running' is trusted only while a process holds the run folder's flock; a lock left
    by a killed process (whatever pid it names, even a live or reused one) reads as partial."""
    cfg = smoke(tmp_path)
    planned = plan_stage(STAGES, cfg, "datagen")[-1]
    lock = {"fingerprint": planned.fingerprint, "status": "running", "attempts": 1}
    lock["host"], lock["pid"] = socket.gethostname(), os.getpid()
    cache.write_json_atomic(planned.run_dir / "lock.json", lock)

    with cache.exclusive_run(planned.run_dir, "datagen"):  # a live run holds the lock
        assert plan_stage(STAGES, cfg, "datagen")[-1].state == "running"

    assert plan_stage(STAGES, cfg, "datagen")[-1].state == "partial"
    rows = {r.name: r.state for r in runner.status(STAGES, cfg)}
    assert rows["datagen"] == "partial"
    assert rows["objects"] == "missing"


def test_folder_without_lock_is_partial_and_foreign_lock_is_refused(tmp_path):
    cfg = smoke(tmp_path)
    planned = plan_stage(STAGES, cfg, "objects")[0]
    planned.run_dir.mkdir(parents=True)
    assert plan_stage(STAGES, cfg, "objects")[0].state == "partial"
    cache.write_json_atomic(planned.run_dir / "lock.json", {"fingerprint": "f" * 64})
    with pytest.raises(StageError, match="holds another run"):
        plan_stage(STAGES, cfg, "objects")


def test_status_reports_progress(tmp_path):
    registry = counting_stage.make_registry()
    cfg = counting_stage.config_for(tmp_path / "runs")
    run_stage(registry, cfg, "count", echo=lambda line: None)
    (row,) = runner.status(registry, cfg)
    assert row.state == "complete"
    assert row.progress == {"done": 30, "total": 30, "unit": "items"}


# --------------------------------------------------------------------------- kill -9 and resume


def item_files(run_dir: Path) -> dict[str, bytes]:
    items = run_dir / counting_stage.ITEMS_DIR
    return {p.relative_to(items).as_posix(): p.read_bytes() for p in sorted(items.rglob("*"))}


def test_killed_run_resumes_to_the_same_result(tmp_path):
    n = counting_stage.N_ITEMS
    root = tmp_path / "killed"
    cfg = counting_stage.config_for(root)
    registry = counting_stage.make_registry()
    run_dir = plan_stage(registry, cfg, "count")[0].run_dir
    items = run_dir / counting_stage.ITEMS_DIR

    proc = subprocess.Popen(
        [sys.executable, str(COUNTING_SCRIPT), str(root), "0.05"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
    )
    try:
        deadline = time.monotonic() + 30
        while len(list(items.glob("item_*.txt"))) < 3:
            if proc.poll() is not None:
                pytest.fail(f"stage process ended early ({proc.returncode}): {proc.stderr.read()}")
            if time.monotonic() > deadline:
                pytest.fail("stage process wrote no items in 30 s")
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    done = len(list(items.glob("item_*.txt")))
    assert 3 <= done < n
    lock = read_lock(run_dir)
    assert (lock["status"], lock["attempts"], lock["pid"]) == ("running", 1, proc.pid)
    assert plan_stage(registry, cfg, "count")[0].state == "partial"

    lines: list[str] = []
    run_stage(registry, cfg, "count", echo=lines.append)
    assert lines == [f"resume count -> {run_dir}"]
    lock = read_lock(run_dir)
    assert (lock["status"], lock["attempts"]) == ("complete", 2)

    reference = counting_stage.config_for(tmp_path / "reference")
    ref_dir = run_stage(registry, reference, "count", echo=lambda line: None)[0].run_dir
    assert ref_dir.name == run_dir.name  # same fingerprint, other run_root
    assert read_lock(ref_dir)["attempts"] == 1
    expected = {f"item_{i:03d}.txt": counting_stage.item_bytes(0, i) for i in range(n)}
    assert item_files(ref_dir) == expected
    assert item_files(run_dir) == expected


# --------------------------------------------------------------------------- the toolkit stages' code


def stage_code(name: str) -> set[str]:
    return set(code.entry_closure(STAGES[name].entry))


def test_code_version_hashes_each_module_the_entry_runs():
    import maskrg.train

    version = code.code_version("maskrg.stage:run_train")
    assert version["maskrg.train"] == file_sha256(Path(maskrg.train.__file__))
    assert set(version) == {"toolkit", *code.entry_closure("maskrg.stage:run_train")}
    with pytest.raises(StageError, match="cannot be found"):
        code.code_version("maskrg.no_such_module:run")


def imported_by(*modules: str) -> set[str]:
    """The toolkit modules Python really loads when importing `modules`."""
    statement = f"import sys, {', '.join(modules)}"
    program = f"{statement}; print(' '.join(sys.modules))"
    out = subprocess.run(
        [sys.executable, "-c", program], capture_output=True, text=True, check=True
    )
    return {m for m in out.stdout.split() if m.split(".")[0] in code.TOOLKIT_PACKAGES}


def test_training_code_covers_every_module_training_imports():
    # Python's own import of the training modules checks the source walk from the other side.
    assert imported_by("maskrg.train") <= stage_code("train-maskrg")
    pushing = imported_by("pushdqn.train", "pushdqn.scoring", "maskrg.scorer", "pushdqn.heaps")
    assert pushing <= stage_code("train-pushdqn")
    assert imported_by("datagen.generate", "datagen.writer") <= stage_code("datagen")


def test_evaluation_code_stays_out_of_training_fingerprints():
    # Editing the COCO report or the benchmark must not throw away a trained model.
    assert not {"maskrg.evaluate", "maskrg.eval_stage", "maskrg.overlay"} & stage_code(
        "train-maskrg"
    )
    evaluation = {"pushdqn.benchmark", "pushdqn.eval_stage", "pushdqn.play", "maskrg.evaluate"}
    assert not evaluation & stage_code("train-pushdqn")
    assert "pushdqn.benchmark" in stage_code("eval-pushdqn")
    assert stage_code("train-pushdqn") - {"pushdqn.stage"} < stage_code("eval-pushdqn")
    # The dataset writer knows no torch, no viewer: its code is datagen's simulation and I/O.
    assert {m.split(".")[0] for m in stage_code("datagen")} == {"common", "datagen"}


def test_the_decomposition_does_not_follow_the_dataset_settings():
    # Decomposing an object set takes minutes to hours: editing a physics setting, the scene
    # simulation or the COCO writer must not make a new objects run.
    objects = stage_code("objects")
    assert {"datagen.objects", "datagen.objects_stage", "datagen.object_sets"} <= objects
    unrelated = {
        "datagen.config",
        "datagen.coco",
        "datagen.sim",
        "datagen.physics",
        "datagen.stage",
    }
    assert not unrelated & objects


# --------------------------------------------------------------------------- extendable keys


def test_asking_for_more_iterations_continues_the_run_and_remakes_what_used_it(tmp_path):
    calls: list[tuple[str, int]] = []

    def train(ctx):
        # A resumable trainer: one line per iteration, continuing from the lines already there.
        log = ctx.run_dir / "iterations.txt"
        done = len(log.read_text().splitlines()) if log.exists() else 0
        calls.append(("train", done))
        with log.open("a") as f:
            for i in range(done + 1, ctx.config.pushdqn.iterations + 1):
                f.write(f"{i}\n")

    def bench(ctx):
        calls.append(("bench", len((ctx.upstream["train"] / "iterations.txt").read_text().split())))
        # While it reads the run, no other process may continue or rerun it.
        with pytest.raises(StageError, match="a downstream stage is reading"):
            with cache.exclusive_run(ctx.upstream["train"], "train"):
                pass

    registry = StageRegistry(
        [
            Stage(
                "train",
                "t",
                entry=train,
                config_keys=("pushdqn",),
                extendable=("pushdqn.iterations",),
            ),
            Stage("bench", "b", upstream=("train",), entry=bench),
        ]
    )

    def cfg(iterations: int) -> Config:
        return smoke(tmp_path, f"pushdqn.iterations={iterations}")

    lines: list[str] = []
    first = run_stage(registry, cfg(3), "bench", echo=lines.append)
    assert calls == [("train", 0), ("bench", 3)]
    run_stage(registry, cfg(3), "bench", echo=lines.append)
    assert len(calls) == 2  # both complete
    # More iterations: the same folder, continued from where it stopped; the benchmark anew.
    plan = plan_stage(registry, cfg(5), "bench")
    assert plan[0].state == "shorter" and plan[0].run_dir == first[0].run_dir
    assert plan[0].fingerprint == first[0].fingerprint
    assert plan[0].identity != first[0].identity and plan[1].run_dir != first[1].run_dir
    assert "asked: pushdqn.iterations=5" in runner.describe(plan[0])
    lines.clear()
    run_stage(registry, cfg(5), "bench", echo=lines.append)
    assert calls[2:] == [("train", 3), ("bench", 5)]
    assert lines[0] == f"extend train -> {first[0].run_dir}"
    assert (first[0].run_dir / "iterations.txt").read_text().split() == list("12345")
    lock = read_lock(first[0].run_dir)
    assert (lock["status"], lock["config"]["pushdqn"]["iterations"]) == ("complete", 5)
    assert lock["extent"] == {"pushdqn.iterations": 5} and lock["identity"] == plan[0].identity
    assert [c["extent"]["pushdqn.iterations"] for c in lock["completions"]] == [3, 5]
    assert read_lock(plan[1].run_dir)["upstream"] == {"train": plan[0].identity}
    # Fewer than the run reached: refused (it keeps only its last state), also when a downstream
    # stage is the target; the message names the command that trains anew.
    assert plan_stage(registry, cfg(4), "train")[0].state == "longer"
    with pytest.raises(
        StageError,
        match=r"pushdqn.iterations=5, past the pushdqn.iterations=4 .*"
        r"`pipelines run train --force --set pushdqn.iterations=4`",
    ):
        run_stage(registry, cfg(4), "bench", echo=lines.append)
    assert len(calls) == 4
    lines.clear()
    run_stage(registry, cfg(4), "bench", dry_run=True, echo=lines.append)
    assert lines[0].startswith("would refuse train:") and lines[1].startswith("would run bench")
    lines.clear()
    run_stage(registry, cfg(7), "bench", dry_run=True, echo=lines.append)
    assert lines[0] == f"would extend train -> {first[0].run_dir}"
    assert len(calls) == 4
    run_stage(registry, cfg(4), "train", force=True, echo=lines.append)
    assert calls[4] == ("train", 0)
    assert read_lock(first[0].run_dir)["config"]["pushdqn"]["iterations"] == 4


def test_an_extendable_key_must_be_a_key_of_a_section_the_stage_reads():
    with pytest.raises(ValueError, match="extendable key 'maskrg.epochs'"):
        Stage("t", "t", entry=noop, config_keys=("pushdqn",), extendable=("maskrg.epochs",))
    with pytest.raises(ValueError, match="'section.key'"):
        Stage("t", "t", entry=noop, config_keys=("seed",), extendable=("seed",))


def test_train_pushdqn_iterations_are_extendable_and_downstream_follows_them(tmp_path):
    def plans(iterations: int) -> dict[str, runner.PlannedStage]:
        cfg = smoke(tmp_path, f"pushdqn.iterations={iterations}")
        return {p.name: p for p in plan_stage(STAGES, cfg, "eval-pushdqn")}

    a, b = plans(100), plans(200)
    assert a["train-pushdqn"].fingerprint == b["train-pushdqn"].fingerprint
    assert a["train-pushdqn"].identity != b["train-pushdqn"].identity
    assert a["eval-pushdqn"].fingerprint != b["eval-pushdqn"].fingerprint
    assert a["eval-pushdqn"].upstream["train-pushdqn"] == a["train-pushdqn"].identity
