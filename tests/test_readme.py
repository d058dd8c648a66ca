"""README.md tells the truth: every ```python block runs as written (on the CPU, at tiny size), its
commands exist, and what it links is in the repository.

The size/device marker: a line ending in ``# readme-test: name=value, name2=value2`` has each
``name=...`` keyword argument on that line replaced by ``name=value`` before the block runs (every
named argument must be found there); the block as written must still compile."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
MARKER = re.compile(r"#\s*readme-test:\s*(?P<subs>.+)$")


def python_blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


def substitute(block: str) -> str:
    """Apply the ``# readme-test:`` markers of ``block`` (ValueError for a name not on its line)."""
    out = []
    for line in block.splitlines():
        m = MARKER.search(line)
        if m:
            code = line[: m.start()]
            for sub in re.split(r",\s*(?=\w+=)", m.group("subs").strip()):
                name, value = sub.split("=", 1)
                pat = re.compile(rf"\b{re.escape(name.strip())}=(\"[^\"]*\"|'[^']*'|[^,)\s]+)")
                if not pat.search(code):
                    raise ValueError(f"readme-test marker: no {name.strip()}=... on the line {line!r}")
                code = pat.sub(lambda _m, n=name.strip(), v=value.strip(): f"{n}={v}", code)
            line = code.rstrip()
        out.append(line)
    return "\n".join(out) + "\n"


def test_marker_substitution_is_strict():
    assert substitute('env = E(cfg, num_envs=4096, device="cuda:0")  # readme-test: num_envs=4, device="cpu"') == (
        'env = E(cfg, num_envs=4, device="cpu")\n'
    )
    with pytest.raises(ValueError, match="no seed="):
        substitute("env = E(num_envs=8)  # readme-test: seed=1")


BLOCKS = python_blocks(README.read_text())


def test_readme_has_python_blocks():
    assert BLOCKS, "README.md has no ```python block"


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_python_block_runs(index):
    block = BLOCKS[index]
    compile(block, f"README.md python block {index}", "exec")  # valid as written
    namespace: dict = {"__name__": f"readme_block_{index}"}
    exec(compile(substitute(block), f"README.md python block {index} (test sizes)", "exec"), namespace)
    if "H1GoalEnv(" in block:  # the shapes its comment states, at the test's env count
        n = namespace["env"].num_envs
        assert tuple(namespace["obs"]["policy"].shape) == (n, 72) and tuple(namespace["obs"]["critic"].shape) == (n, 88)
        assert "(4096, 72)" in block and "(4096, 88)" in block


def test_readme_commands_exist_and_links_resolve():
    from warploco.cli import _commands

    text = README.read_text()
    known = set(_commands())
    used = set(re.findall(r"^warploco ([a-z][a-z-]*)", text, flags=re.M))
    used |= set(re.findall(r"`warploco ([a-z][a-z-]*)", text))
    assert used and used <= known, used - known
    assert "../shared" not in text, "README links outside the repository"
    for link in re.findall(r"\]\(([^)#:]+)\)", text):
        assert (ROOT / link).exists(), link
    assert (ROOT / "docs" / "DESIGN.md").is_file() and "docs/DESIGN.md" in text
