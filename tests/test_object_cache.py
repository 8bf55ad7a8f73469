"""The export's object cache (arnac_torch/deploy/object_cache.py): a compile it has done before
is skipped, anything else reaches the compiler, and the package is the same bits either way.

The compiler behind the wrapper is a seam (``compiler(store, real)``): the unit tests put a
small shell script there that writes what it was asked and counts its runs; the last test runs
the real export, g++ and all.
"""

from __future__ import annotations

import os
import stat
import subprocess
from pathlib import Path

import pytest
import torch

from arnac_torch.deploy import object_cache

FAKE = """#!/bin/sh
# a "compiler": the object is the source's text and the flags; each compile leaves a mark
[ "$1" = "--version" ] && {{ echo "fake 1.0"; exit 0; }}
echo run >> "{runs}"
out=""; src=""; prev=""
for a in "$@"; do
  [ "$prev" = "-o" ] && out="$a"
  case "$a" in *.cpp) src="$a";; esac
  [ "$a" = "--fail" ] && exit 3
  prev="$a"
done
[ -n "$out" ] && {{ cat "$src"; echo "$@"; }} > "$out"
exit 0
"""


@pytest.fixture
def cxx(tmp_path):
    """``(compile(*args) -> exit code, runs() -> how often the real compiler ran, log())``."""
    runs, log = tmp_path / "runs.txt", tmp_path / "log.txt"
    real = tmp_path / "fake-cxx"
    real.write_text(FAKE.format(runs=runs))
    real.chmod(0o755)
    shim = object_cache.compiler(tmp_path / "store", str(real))

    def compile_(*args):
        env = {"PATH": "/usr/bin:/bin", object_cache.LOG: str(log)}
        return subprocess.run([shim, *map(str, args)], cwd=tmp_path, env=env).returncode

    def count() -> int:
        return len(runs.read_text().splitlines()) if runs.exists() else 0

    return compile_, count, log


def _source(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "a.cpp"
    path.write_text(text)
    return path


def test_a_compile_done_before_is_copied_not_run(tmp_path, cxx):
    compile_, runs, log = cxx
    src = _source(tmp_path, "int f() { return 1; }\n")
    assert compile_("-O1", "-c", src, "-o", tmp_path / "a.o") == 0
    first = (tmp_path / "a.o").read_bytes()
    before = runs()
    (tmp_path / "a.o").unlink()
    assert compile_("-O1", "-c", src, "-o", tmp_path / "a.o") == 0
    assert (tmp_path / "a.o").read_bytes() == first
    assert runs() == before == 1  # the compiler ran once
    assert [line.split()[0] for line in log.read_text().splitlines()] == ["miss", "hit"]
    (stored,) = (tmp_path / "store").glob("*.o")  # at the umask's mode, no temporary left
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(stored.stat().st_mode) == 0o666 & ~mask
    assert not list((tmp_path / "store").glob(".*.tmp"))


def test_inductors_appended_comments_hit_but_code_and_flags_miss(tmp_path, cxx):
    compile_, _, log = cxx
    src = _source(tmp_path, "int f() { return 1; }\n")
    out = tmp_path / "a.o"
    compile_("-O1", "-c", src, "-o", out)
    src.write_text(src.read_text() + "\n// Compile cmd\n// g++ a.cpp -c -o a.o\n\n")
    compile_("-O1", "-c", src, "-o", out)  # the same code: a hit
    compile_("-O3", "-c", src, "-o", out)  # other flags
    src.write_text("int f() { return 2; }\n")
    compile_("-O1", "-c", src, "-o", out)  # other code
    src.write_text("// a comment\nint f() { return 2; }\n")
    compile_("-O1", "-c", src, "-o", out)  # a comment that moves the code's lines
    words = [line.split()[0] for line in log.read_text().splitlines()]
    assert words == ["miss", "hit", "miss", "miss", "miss"]
    assert "int f() { return 2; }" in out.read_text()


def test_other_commands_and_failures_reach_the_compiler_and_store_nothing(tmp_path, cxx):
    compile_, runs, log = cxx
    src = _source(tmp_path, "int f();\n")
    assert compile_(src, "-shared", "-o", tmp_path / "a.so") == 0  # a link: no -c
    assert compile_("--fail", "-c", src, "-o", tmp_path / "b.o") == 3
    assert compile_("--fail", "-c", src, "-o", tmp_path / "b.o") == 3  # still runs: not stored
    assert runs() == 3
    assert not log.exists()
    assert not list((tmp_path / "store").glob("*.o"))


def _generated(package: Path) -> tuple[list[str], set[str]]:
    """A package's generated C++ (less the comments naming its build paths) and the flags of
    its compile commands (inductor appends them to each source as comments)."""
    import zipfile

    codes, flags = [], set()
    with zipfile.ZipFile(package) as archive:
        for name in (n for n in archive.namelist() if n.endswith(".cpp")):
            lines = archive.read(name).decode().splitlines()
            commands = [x for x in lines if x.startswith("// ") and " -o " in x]
            flags |= {word for c in commands for word in c.split() if word.startswith("-")}
            while lines and (not lines[-1].strip() or lines[-1].startswith("//")):
                lines.pop()
            codes.append("\n".join(x for x in lines if not x.startswith("// Triton kernels")))
    return sorted(codes), flags


@pytest.mark.slow
def test_a_cached_export_is_the_same_package(tmp_path, monkeypatch):
    """The tiny arnac exported without the cache, then with it twice: the third export compiles
    nothing; the three packages hold the same generated C++ built with the same flags (the
    wrapper is g++ to inductor: its pragmas, flags and precompiled headers), and their ``init``
    and ``step`` give the same bits."""
    from test_deploy import TINY, deployed, experiment
    from torch._inductor.package import load_package

    from arnac_torch import export_controller, save_controller

    exp = experiment(TINY)
    checkpoint = tmp_path / "arnac.pt"
    save_controller(checkpoint, deployed(exp, "arnac"), name="arnac", dt=exp.spec.dt,
                    robot=exp.robot)  # fmt: skip
    log = tmp_path / "objects.txt"
    monkeypatch.setenv(object_cache.LOG, str(log))
    export_controller(checkpoint, tmp_path / "plain.pt2", cache=False)
    assert not log.exists()
    export_controller(checkpoint, tmp_path / "first.pt2")
    log.unlink(missing_ok=True)
    export_controller(checkpoint, tmp_path / "cached.pt2")
    words = [line.split()[0] for line in log.read_text().splitlines()]
    assert words and set(words) == {"hit"}, words
    plain, cached = _generated(tmp_path / "plain.pt2"), _generated(tmp_path / "cached.pt2")
    assert plain[0] == cached[0]
    assert plain[1] == cached[1] and "-O3" in plain[1]

    generator = torch.Generator().manual_seed(0)
    q, qd, q_d, qd_d, qdd_d = (torch.randn(1, 2, generator=generator, dtype=torch.float64)
                               for _ in range(5))  # fmt: skip
    outputs = []
    for name in ("plain", "first", "cached"):
        package = str(tmp_path / f"{name}.pt2")
        weights = load_package(package, "init")(q)[0].clone()
        step = load_package(package, "step")(q, qd, q_d, qd_d, qdd_d, weights)
        outputs.append([weights, *(t.clone() for t in step)])
    for plain, *cached in zip(*outputs, strict=True):
        assert all(torch.equal(plain, other) for other in cached)
