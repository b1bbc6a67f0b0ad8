"""Tests for the set-up layer: the Python finder used by scripts/setup.sh, and setup.sh's extras
and stamps."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FINDER = ROOT / "scripts" / "find_python.sh"
MESSAGE = "vmenv needs Python >= 3.12"
BASH = shutil.which("bash") or "/bin/bash"


def run_finder(env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [BASH, str(FINDER)],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        stdin=subprocess.DEVNULL,
    )


def write_exe(path: Path, body: str) -> None:
    path.write_text(body)
    path.chmod(0o755)


def clean_env(path: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYENV")}
    env["PATH"] = path
    return env


def test_finder_with_real_path_finds_python_312_or_newer():
    proc = run_finder(dict(os.environ))
    assert proc.returncode == 0, proc.stderr
    exe = proc.stdout.strip().splitlines()[-1]
    out = subprocess.run(
        [exe, "-c", "import sys;print(tuple(sys.version_info[:2]))"],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout.strip()
    assert eval(out) >= (3, 12), (exe, out)


def test_finder_fails_clearly_when_only_python_311(tmp_path: Path):
    # A fake python3 that claims to be 3.11: fails the version check.
    write_exe(
        tmp_path / "python3",
        "#!/bin/sh\n"
        'if [ "$1" = "--version" ]; then echo "Python 3.11.9"; exit 0; fi\n'
        "exit 1\n",
    )
    proc = run_finder(clean_env(str(tmp_path)))
    assert proc.returncode != 0
    assert MESSAGE in proc.stderr
    assert "pyenv install 3.12" in proc.stderr
    assert proc.stdout.strip() == ""


def test_finder_skips_failing_shims_and_uses_next(tmp_path: Path):
    # python3.13 / python3.12 behave like pyenv shims without PYENV_VERSION:
    # they exist but fail. python3 is a real interpreter >= 3.12.
    fail = "#!/bin/sh\necho 'pyenv: python3.x: command not found' >&2\nexit 127\n"
    write_exe(tmp_path / "python3.13", fail)
    write_exe(tmp_path / "python3.12", fail)
    write_exe(tmp_path / "python3", f'#!/bin/sh\nexec "{sys.executable}" "$@"\n')
    proc = run_finder(clean_env(str(tmp_path)))
    assert proc.returncode == 0, proc.stderr
    exe = proc.stdout.strip()
    assert Path(exe).is_file()
    assert Path(exe).resolve() == Path(sys.executable).resolve() or exe == sys.executable


def test_finder_uses_newest_pyenv_version_that_runs(tmp_path: Path):
    # No python on PATH; a fake pyenv lists versions, the newest one is broken.
    versions = tmp_path / "pyenv-root" / "versions"
    good = versions / "3.12.4" / "bin"
    good.mkdir(parents=True)
    write_exe(good / "python3", f'#!/bin/sh\nexec "{sys.executable}" "$@"\n')
    broken = versions / "3.14.0" / "bin"
    broken.mkdir(parents=True)
    write_exe(broken / "python3", "#!/bin/sh\nexit 1\n")
    bindir = tmp_path / "bin"
    bindir.mkdir()
    write_exe(
        bindir / "pyenv",
        "#!/bin/sh\n"
        'case "$1" in\n'
        "  versions) printf '3.11.7\\n3.12.4\\n3.14.0\\n3.13.0t\\nminiconda3\\n' ;;\n"
        f"  root) echo '{tmp_path / 'pyenv-root'}' ;;\n"
        "esac\n",
    )
    # `env` is used for the PYENV_VERSION fallback; python3.14 does not exist.
    env_bin = shutil.which("env")
    if env_bin:
        os.symlink(env_bin, bindir / "env")
    proc = run_finder(clean_env(str(bindir)))
    assert proc.returncode == 0, proc.stderr
    assert Path(proc.stdout.strip()).resolve() == Path(sys.executable).resolve()


def test_scripts_have_valid_bash_syntax():
    scripts = sorted((ROOT / "scripts").glob("*.sh")) + [ROOT / ".ci" / "run"]
    for script in scripts:
        proc = subprocess.run(
            [BASH, "-n", str(script)], capture_output=True, text=True, timeout=30
        )
        assert proc.returncode == 0, (script, proc.stderr)


# -- setup.sh: extras and stamps ------------------------------------------------------------------

def _fake_checkout(tmp_path: Path) -> Path:
    """A copy of the set-up script beside a pyproject.toml and a lock, whose .venv python runs
    this interpreter but only logs pip commands (so no install happens)."""
    root = tmp_path / "repo"
    (root / "scripts").mkdir(parents=True)
    shutil.copy(ROOT / "scripts" / "setup.sh", root / "scripts" / "setup.sh")
    (root / "pyproject.toml").write_text('[project]\nname = "x"\n[project.optional-dependencies]\ntest = ["pytest"]\n'
                                         'dask = ["dask"]\n')
    (root / "requirements-lock.txt").write_text("numpy==2.0\n")
    (root / ".venv" / "bin").mkdir(parents=True)
    write_exe(root / ".venv" / "bin" / "python",
              f'#!{BASH}\nif [[ "$1 $2" == "-m pip" ]]; then echo "$@" >> "{root}/pip.log"; exit 0; fi\n'
              f'exec "{sys.executable}" "$@"\n')
    return root


def _setup(root: Path, *args: str) -> tuple[subprocess.CompletedProcess[str], list[str]]:
    log = root / "pip.log"
    log.unlink(missing_ok=True)
    env = {k: v for k, v in os.environ.items() if k != "VMENV_UNPINNED"}
    proc = subprocess.run([BASH, str(root / "scripts" / "setup.sh"), *args], capture_output=True, text=True,
                          timeout=120, env=env, stdin=subprocess.DEVNULL)
    lines = log.read_text().splitlines() if log.exists() else []
    installs = [line for line in lines if "install" in line.split() and "--upgrade pip" not in line]
    return proc, installs


def test_setup_installs_the_runtime_alone_and_the_extras_only_when_asked(tmp_path: Path):
    root = _fake_checkout(tmp_path)
    proc, installs = _setup(root)  # the demo's set-up: no test extras
    assert proc.returncode == 0, proc.stderr
    assert [i.split()[-1] for i in installs] == ["."]
    proc, installs = _setup(root, "test")  # the tests after the demo: the extras are missing
    assert proc.returncode == 0, proc.stderr
    assert [i.split()[-1] for i in installs] == [".[test]"]
    for args in ((), ("test",)):  # neither the demo nor the tests after that reinstall anything
        proc, installs = _setup(root, *args)
        assert proc.returncode == 0 and installs == [], (args, installs, proc.stdout)


def test_setup_with_extras_first_leaves_nothing_for_the_runtime(tmp_path: Path):
    root = _fake_checkout(tmp_path)
    assert _setup(root, "test")[1] != []
    proc, installs = _setup(root)
    assert proc.returncode == 0 and installs == [], proc.stdout


def test_setup_reinstalls_when_the_lock_changes(tmp_path: Path):
    root = _fake_checkout(tmp_path)
    _setup(root, "test")
    (root / "requirements-lock.txt").write_text("numpy==2.1\n")
    assert [i.split()[-1] for i in _setup(root)[1]] == ["."]
    assert [i.split()[-1] for i in _setup(root, "test")[1]] == [".[test]"]


@pytest.mark.parametrize("args, message", [(("tset",), "unknown extras"), (("test;rm",), "usage"),
                                           (("test", "dask"), "usage")])
def test_setup_refuses_unknown_or_malformed_extras(tmp_path: Path, args, message):
    root = _fake_checkout(tmp_path)
    proc, installs = _setup(root, *args)
    assert proc.returncode == 2 and message in proc.stderr and installs == []
