"""The lock file agrees with pyproject.toml: every dependency is pinned, inside its range."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]
PIN = re.compile(r"^([A-Za-z0-9_.\-]+)==(\S+) \\$", re.M)


def _pins() -> dict[str, str]:
    text = (ROOT / "requirements" / "lock.txt").read_text()
    return {canonicalize_name(name): version for name, version in PIN.findall(text)}


def test_every_dependency_is_pinned_with_hashes_inside_its_range():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    wanted = [*project["dependencies"], *project["optional-dependencies"]["dev"]]
    pins = _pins()
    problems = []
    for line in wanted:
        req = Requirement(line)
        pinned = pins.get(canonicalize_name(req.name))
        if pinned is None:
            problems.append(f"{req.name} is not in the lock")
        elif not req.specifier.contains(pinned, prereleases=True):
            problems.append(f"{req.name}=={pinned} is outside {req.specifier}")
    assert not problems, f"{problems}: run `make lock` after editing pyproject.toml"
    # pip's hash-checking mode needs a hash for every pin: a pin line is always followed by one.
    lines = (ROOT / "requirements" / "lock.txt").read_text().splitlines()
    for k, line in enumerate(lines):
        if PIN.match(line + "\n"):
            assert lines[k + 1].strip().startswith("--hash=sha256:"), line


def test_the_pins_the_lock_must_hold():
    pins = _pins()
    for line in (ROOT / "requirements" / "lock.in").read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            req = Requirement(line)
            assert req.specifier.contains(pins[canonicalize_name(req.name)]), line
