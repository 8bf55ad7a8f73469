"""The compiler an export hands to AOTInductor: g++, with the objects it already built kept.

An export is mostly g++ on the C++ that AOTInductor generates (a wrapper and a kernel file per
model), and AOTInductor runs it every time: inductor's FX graph cache is bypassed in AOT mode.
Yet a retrained controller of the same config generates byte-identical C++ (the weights are data,
linked in from a file of their own), and so does a second export of one checkpoint. This module
is a compiler wrapper (torch's ``cpp.cxx`` option, see :func:`compiler`): a compile of one source
to one object (``-c SRC -o OBJ``) is looked up by the sha256 of the real compiler's version,
torch's version, the working directory, the command line, and the code of the source and of
every ``-include`` d header (less the comments inductor appends); a hit copies the stored
object, a miss compiles and stores it. Every other command (a precompiled header, the link)
goes to the real compiler untouched. The wrapper bears the real compiler's name, so inductor
picks the same flags and writes the same code as without it; g++ is deterministic for a given
source and flags, so a hit is the object a miss would build.

It runs as a script by its path (``python object_cache.py ARGS``), so a compile does not pay
for importing torch; the real compiler, the store and an optional log come from the environment.
Decision note: docs/decisions/2026-12-24-object-cache.md.
"""

from __future__ import annotations

import hashlib
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

REAL = "ARNAC_REAL_CXX"  # the compiler torch would have run
STORE = "ARNAC_OBJECT_STORE"  # where the objects live, one file per key
LOG = "ARNAC_OBJECT_LOG"  # optional: a line "hit" or "miss" per cacheable compile
SALT = "ARNAC_OBJECT_SALT"  # part of every key: torch's version (its headers' code)
SOURCES = (".c", ".cc", ".cpp", ".cxx", ".s", ".S")


def cache_key(real: str, argv: list[str], cwd: str) -> str | None:
    """The key of a one-source ``-c`` compile, or None for a command that is not one."""
    if "-c" not in argv or "-o" not in argv:
        return None
    sources = [a for a in argv if a.endswith(SOURCES) and not a.startswith("-")]
    if len(sources) != 1 or not Path(sources[0]).is_file():
        return None
    version = subprocess.run([real, "--version"], capture_output=True, check=True).stdout
    digest = hashlib.sha256(version + os.environ.get(SALT, "").encode() + b"\0")
    for part in (cwd, *argv):
        digest.update(part.encode() + b"\0")
    included = [b for a, b in zip(argv, argv[1:], strict=False) if a == "-include"]
    for path in (*sources, *included):
        digest.update(code_bytes(Path(path)))
    return digest.hexdigest()


def code_bytes(path: Path) -> bytes:
    """``path``'s bytes less its trailing blank and ``//`` comment lines: inductor appends its
    compile and link commands to a source as comments at each build, which changes no code
    (nor a line number)."""
    lines = path.read_bytes().splitlines(keepends=True)
    while lines and (not lines[-1].strip() or lines[-1].lstrip().startswith(b"//")):
        lines.pop()
    return b"".join(lines)


def run(argv: list[str]) -> int:
    """Compile as ``$ARNAC_REAL_CXX argv`` would, through the store where the command allows."""
    real, store = os.environ[REAL], os.environ.get(STORE)
    key = cache_key(real, argv, os.getcwd()) if store else None
    if key is None:
        return subprocess.run([real, *argv]).returncode
    target = Path(argv[argv.index("-o") + 1])
    stored = Path(store) / f"{key}.o"
    hit = stored.is_file() and _copied(stored, target)
    if not hit:
        code = subprocess.run([real, *argv]).returncode
        if code != 0:
            return code
        _store(target, stored)
    if os.environ.get(LOG):
        with open(os.environ[LOG], "a") as log:
            log.write(("hit" if hit else "miss") + f" {target.name}\n")
    return 0


def _copied(source: Path, target: Path) -> bool:
    """Whether ``source`` could be copied to ``target`` (else the compile runs)."""
    try:
        shutil.copyfile(source, target)
    except OSError:
        return False
    return True


def _store(obj: Path, stored: Path) -> None:
    """``obj`` as ``stored``, whole or not at all (a concurrent export reads one or the other),
    created with mode 0o666 so that the umask applies; a store that cannot be written is
    skipped."""
    tmp = stored.with_name(f".{stored.name}.{os.getpid()}.tmp")  # one writer per process
    try:
        stored.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        with os.fdopen(fd, "wb") as out, open(obj, "rb") as source:
            shutil.copyfileobj(source, out)
        os.replace(tmp, stored)
    except OSError:
        tmp.unlink(missing_ok=True)


def compiler(store: Path, real: str, salt: str = "") -> str:
    """An executable in ``store`` that runs this module with ``real`` (the compiler torch picked)
    behind it: the value for inductor's ``cpp.cxx``. Its file name is ``real``'s own (inductor
    tells gcc from clang by the name, and picks flags, pragmas and the precompiled header's
    suffix by it), in a folder of its own per (store, compiler, ``salt``). ``salt`` (torch's
    version) enters every key. The log, where wanted, is the calling process's
    ``$ARNAC_OBJECT_LOG``."""
    env = {REAL: real, STORE: str(store), SALT: salt}
    assignments = " ".join(f"{k}={shlex.quote(v)}" for k, v in env.items())
    text = (
        "#!/bin/sh\n"
        f'{assignments} exec {shlex.quote(sys.executable)} {shlex.quote(__file__)} "$@"\n'
    )
    folder = store / f"cxx-{hashlib.sha256(text.encode()).hexdigest()[:16]}"
    path = folder / Path(real).name
    if not path.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.chmod(tmp, 0o755)
        os.replace(tmp, path)
    return str(path)


if __name__ == "__main__":
    sys.exit(run(sys.argv[1:]))
