"""The `pipelines` command line, through `pipelines.cli.main` (nothing slow is ever run here)."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from pipelines import cache, cli, runner
from pipelines.config import load_config
from pipelines.stages import STAGES

BUILT = {
    "objects",
    "datagen",
    "layouts",
    "train-maskrg",
    "eval-maskrg",
    "train-pushdqn",
    "eval-pushdqn",
}


@pytest.fixture(autouse=True)
def isolated(tmp_path, monkeypatch):
    """Run in an empty folder (the default relative paths land there), with the real stages
    unable to run, and the root logger as it was (main() adds a handler each call)."""
    monkeypatch.chdir(tmp_path)

    def no_execute(*args, **kwargs):
        raise AssertionError("a CLI test tried to run a real stage")

    monkeypatch.setattr(runner, "_execute", no_execute)
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)


def runs(tmp_path: Path) -> Path:
    return tmp_path / "runs"


def at(tmp_path: Path) -> list[str]:
    """The CLI arguments that put the run root under tmp_path."""
    return ["--set", f"run_root={runs(tmp_path)}"]


def test_list_prints_every_stage(capsys):
    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert [line.split()[0] for line in lines] == [s.name for s in STAGES]
    for line in lines:
        assert line.endswith("[not built yet]") == (line.split()[0] not in BUILT)
    assert "(upstream: objects)" in lines[1]


def test_config_prints_loadable_toml(capsys):
    assert cli.main(["config", "datagen", "--preset", "smoke"]) == 0
    out = capsys.readouterr().out
    assert "scenes = 20" in out.splitlines()
    data = tomllib.loads(out)
    assert set(data) == {"seed", "datagen"}
    assert data["datagen"]["scenes"] == 20
    assert data["datagen"]["image_size"] == 256


def test_config_applies_overrides(capsys):
    assert cli.main(["config", "datagen", "--preset", "smoke", "--set", "datagen.scenes=3"]) == 0
    assert tomllib.loads(capsys.readouterr().out)["datagen"]["scenes"] == 3


def test_config_all_round_trips(tmp_path, capsys):
    assert cli.main(["config", "all", "--preset", "cpu"]) == 0
    path = tmp_path / "all.toml"
    path.write_text(capsys.readouterr().out)
    assert load_config("smoke", files=[path]) == load_config("cpu")


def test_config_of_the_benchmark_stage(capsys):
    assert cli.main(["config", "eval-pushdqn", "--preset", "smoke"]) == 0
    out = capsys.readouterr().out
    assert "[pushdqn_eval]" in out and 'heaps_dir = "data/benchmark/smoke"' in out


def test_status_json_all_missing(tmp_path, capsys):
    assert cli.main(["status", "--json", "--set", f"run_root={runs(tmp_path)}"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["stage"] for r in rows] == [s.name for s in STAGES]
    for row in rows:
        assert row["state"] == ("missing" if row["stage"] in BUILT else "not built")
        assert len(row["fingerprint"]) == 64
        assert Path(row["run_dir"]).parent == runs(tmp_path) / row["stage"]
    assert list(tmp_path.iterdir()) == []
    by_stage = {r["stage"]: r for r in rows}
    train, datagen = by_stage["train-pushdqn"], by_stage["datagen"]
    assert train["extent"] == {"pushdqn.iterations": 40_000}  # the paper's, extendable
    assert train["identity"] != train["fingerprint"]
    assert (datagen["extent"], datagen["identity"]) == (None, datagen["fingerprint"])


def test_status_text_shows_partial_progress(tmp_path, capsys):
    cfg = load_config(overrides=[f"run_root={runs(tmp_path)}"])
    planned = runner.plan_stage(STAGES, cfg, "objects")[0]
    cache.write_json_atomic(
        planned.run_dir / "progress.json", {"done": 3, "total": 9, "unit": "objects"}
    )
    assert cli.main(["status", "--set", f"run_root={runs(tmp_path)}"]) == 0
    lines = {line.split()[0]: line for line in capsys.readouterr().out.splitlines()}
    assert set(lines) == {s.name for s in STAGES}
    assert lines["objects"].split()[1] == "partial"
    assert "(3/9 objects)" in lines["objects"]
    assert lines["datagen"].split()[1] == "missing"
    assert lines["train-maskrg"].split()[1] == "missing"
    assert lines["eval-pushdqn"].split()[1] == "missing"


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["run", "datagen", "--set", "datagen.scene=3"], "Did you mean 'datagen.scenes'"),
        (["run", "datagen", "--set", "datagen.scenes=3.5"], "expects int"),
        (["run", "datagen", "--preset", "tiny"], "Available presets: "),
        (["run", "datagn"], "unknown stage 'datagn'"),
        (["status", "--config", "missing.toml"], "does not exist"),
    ],
)
def test_expected_errors_exit_2_without_traceback(tmp_path, capsys, args, needle):
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ")
    assert needle in err
    assert "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_dry_run_prints_plan_and_creates_nothing(tmp_path, capsys):
    assert cli.main(["run", "datagen", "--dry-run", "--preset", "smoke", *at(tmp_path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 2
    assert out[0].startswith("would run objects -> ")
    assert out[1].startswith("would run datagen -> ")
    assert list(tmp_path.iterdir()) == []


def test_complete_stages_are_skipped(tmp_path, capsys):
    cfg = load_config("smoke", overrides=[f"run_root={runs(tmp_path)}"])
    for planned in runner.plan_stage(STAGES, cfg, "datagen"):
        lock = {"fingerprint": planned.fingerprint, "status": "complete"}
        cache.write_json_atomic(planned.run_dir / "lock.json", lock)
    assert cli.main(["run", "datagen", "--preset", "smoke", *at(tmp_path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in out] == ["skip objects", "skip datagen"]
    assert all("complete with the same fingerprint" in line for line in out)


def test_console_script_module_runs(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "pipelines.cli", "run", "eval-pushdq"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=60,
    )
    assert result.returncode == 2
    # Checked before any stage runs: nothing is written.
    assert result.stderr.startswith("error: unknown stage 'eval-pushdq'")
    assert "Traceback" not in result.stderr
    assert list(tmp_path.iterdir()) == []
