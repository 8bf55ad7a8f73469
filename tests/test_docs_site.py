"""The documentation site stays true: its generated tables are those of the committed result
files, and the guides' code blocks run.

- Every generated region of README.md and docs/ (``<!-- generated: KEY -->``) equals what
  ``scripts/render_docs.py`` renders now from ``docs/results/`` and ``docs/bench/``.
- Every ``bash`` block of a guide is marked ``<!-- test: run -->`` (run here) or
  ``<!-- test: skip (reason) -->`` on the line above it; every ``python`` block runs unless
  marked skip. A page's run-marked shell blocks run first, in order, then its python blocks as
  one script, in a scratch directory that sees the repository's configs/, tests/ and examples/.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import os
import re
import stat
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
#: The pages whose code blocks are a user's instructions.
GUIDES = [DOCS / "getting-started.md", *sorted((DOCS / "guides").glob("*.md"))]
FENCE = re.compile(
    r"(?:<!-- test: (?P<mark>[^\n]*?) -->\n)?^```(?P<lang>[a-z]*)\n(?P<code>.*?)^```$",
    re.S | re.M,
)
SHELL = {"bash", "sh", "shell", "console"}


def _render_module():
    spec = importlib.util.spec_from_file_location("render_docs", ROOT / "scripts/render_docs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _blocks(page: Path) -> list[tuple[str, str | None, str]]:
    text = page.read_text(encoding="utf-8")
    return [(m["lang"], m["mark"], m["code"]) for m in FENCE.finditer(text)]


def _skipped(mark: str | None) -> bool:
    return (mark or "").startswith("skip (")


def _shell_runs(lang: str, mark: str | None) -> bool:
    return lang in SHELL and mark == "run"


def _python_runs(lang: str, mark: str | None) -> bool:
    return lang == "python" and not _skipped(mark)


# -- generated tables ----------------------------------------------------------------------------
def test_rendered_pages_are_current():
    render = _render_module()
    rendered = render.render()
    assert rendered, "no page has a generated region"
    stale = [
        path.relative_to(ROOT).as_posix()
        for path, text in rendered.items()
        if path.read_text(encoding="utf-8") != text
    ]
    assert not stale, f"out of date (run python scripts/render_docs.py): {stale}"


def test_every_result_has_its_provenance():
    for folder in sorted(p for p in (DOCS / "results").iterdir() if p.is_dir()):
        record = _render_module().read_json(folder / "provenance.json")
        for key in ("command", "commit", "date", "torch", "machine", "load"):
            assert record.get(key), f"{folder.name}/provenance.json lacks {key}"
        assert re.fullmatch(r"[0-9a-f]{40}", record["commit"]), folder.name
        for name in record["files"]:
            assert (folder / name).is_file(), f"{folder.name}: {name} listed but missing"


def test_an_unknown_block_is_an_error():
    render = _render_module()
    with pytest.raises(KeyError, match="unknown generated block"):
        render.render_text("<!-- generated: nosuch:paper -->\n<!-- end generated: nosuch:paper -->")


# -- what the guides say about the code ----------------------------------------------------------
def _config_fields(cls) -> list[str]:
    if dataclasses.is_dataclass(cls):
        return [f.name for f in dataclasses.fields(cls)]
    return list(cls.model_fields)  # a pydantic model


def test_the_gains_guide_lists_every_gain_key():
    from arnac_torch.pipeline import config

    keys = set(
        re.findall(r"^\| `gains\.([a-z_.]+)` \|", (DOCS / "guides/gains.md").read_text(), re.M)
    )
    fields = set(_config_fields(config.GainsConfig))
    assert fields <= keys, f"gains keys the guide does not list: {sorted(fields - keys)}"
    listed = {k for k in keys if "." not in k}
    assert listed <= fields, f"the guide lists keys the config lacks: {sorted(listed - fields)}"


def test_every_robot_the_docs_name_is_a_builtin():
    from arnac_torch.robots.urdf import BUILTIN_ROBOTS

    pages = [ROOT / "README.md", *DOCS.rglob("*.md")]
    named = set()
    for page in pages:
        text = page.read_text(encoding="utf-8")
        named |= set(re.findall(r"robot\.urdf=([A-Za-z0-9_]+)\b(?![./])", text))
        named |= set(re.findall(r"load_robot\(\"([A-Za-z0-9_]+)\"", text))
    missing = sorted(named - set(BUILTIN_ROBOTS))
    assert not missing, f"the docs name robots that are not builtin: {missing}"


def test_every_shell_block_of_the_guides_is_marked():
    unmarked = []
    for page in GUIDES:
        for lang, mark, code in _blocks(page):
            if lang in SHELL and not (mark == "run" or _skipped(mark)):
                unmarked.append(f"{page.relative_to(ROOT)}: {code.splitlines()[0]}")
    marks = "<!-- test: run --> or <!-- test: skip (why) -->"
    assert not unmarked, f"shell blocks without {marks}: " + "; ".join(unmarked)


# -- the guides' code blocks run -----------------------------------------------------------------
def _scratch(tmp_path: Path) -> dict[str, str]:
    """A scratch directory seeing the repository's inputs, and a ``python`` that imports it."""
    for name in ("configs", "tests", "examples"):
        (tmp_path / name).symlink_to(ROOT / name)
    bin_dir = tmp_path / ".bin"
    bin_dir.mkdir()
    shim = bin_dir / "python"
    shim.write_text(
        "#!/bin/sh\n"
        f'export PYTHONPATH="${{PYTHONPATH:+$PYTHONPATH:}}{ROOT}"\n'
        f'exec "{sys.executable}" "$@"\n'
    )
    shim.chmod(shim.stat().st_mode | stat.S_IEXEC)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"
    env["MPLBACKEND"] = "Agg"
    return env


def _run(cmd: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


RUNNABLE = [
    page
    for page in GUIDES
    if any(_shell_runs(lang, mark) or _python_runs(lang, mark) for lang, mark, _ in _blocks(page))
]


@pytest.mark.slow
@pytest.mark.parametrize("page", RUNNABLE, ids=lambda p: p.relative_to(DOCS).as_posix())
def test_the_code_blocks_of_a_guide_run(page, tmp_path):
    env = _scratch(tmp_path)
    blocks = _blocks(page)
    ran = 0
    for lang, mark, code in blocks:
        if _shell_runs(lang, mark):
            out = _run(["bash", "-eo", "pipefail", "-c", code], tmp_path, env)
            assert out.returncode == 0, f"bash block failed:\n{code}\n{out.stdout}\n{out.stderr}"
            ran += 1
    python = [code for lang, mark, code in blocks if _python_runs(lang, mark)]
    if python:
        script = tmp_path / "page.py"
        script.write_text("\n".join(python), encoding="utf-8")
        out = _run(["python", str(script)], tmp_path, env)
        assert out.returncode == 0, f"{page.name}'s python failed:\n{out.stdout}\n{out.stderr}"
        ran += 1
    assert ran, f"{page.name} is listed as runnable but no block of it ran"


def test_the_public_api_page_lists_every_public_name():
    import arnac_torch

    text = (DOCS / "reference/api/public.md").read_text(encoding="utf-8")
    missing = [n for n in arnac_torch.__all__ if f"arnac_torch.{n}" not in text]
    assert not missing, f"reference/api/public.md does not list: {missing}"


def test_the_readme_links_resolve():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    links = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text)
    broken = [link for link in links if "://" not in link and not (ROOT / link).exists()]
    assert not broken, f"README.md links to missing files: {broken}"
    assert len(text.splitlines()) <= 250, "the README is a newcomer's page: 250 lines at most"


def test_every_decision_record_is_in_the_index():
    decisions = ROOT / "docs" / "decisions"
    index = (decisions / "index.md").read_text()
    missing = [p.name for p in sorted(decisions.glob("2*.md")) if f"]({p.name})" not in index]
    assert not missing, f"add a row to docs/decisions/index.md for {missing}"
