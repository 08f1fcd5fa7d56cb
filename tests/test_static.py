"""Lint and types are part of the test command: ruff over the tree, mypy --strict on the packages."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_is_clean() -> None:
    result = subprocess.run([sys.executable, "-m", "ruff", "check", "."], cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout[-4000:]


def test_mypy_strict_is_clean() -> None:
    result = subprocess.run([sys.executable, "-m", "mypy"], cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout[-4000:]


def test_every_equivalent_mutant_names_a_mutant_of_the_code_as_it_is() -> None:
    """``benchmarks/mutation.py`` excludes equivalent mutants by (module, line, column, mutation): an
    edit that moves the line leaves a key that names nothing, and the mutant it meant counts as a
    survivor again with its reason lost. Each key must name a mutant the module has."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import mutation
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    present = {(m.module, m.line, m.column, m.description)
               for module in {key[0] for key in mutation.EQUIVALENT} for m in mutation.enumerate_mutants(module)}
    assert [key for key in mutation.EQUIVALENT if key not in present] == []
    assert set(mutation.TESTS) <= {str(p.relative_to(ROOT)) for p in ROOT.glob("*/**/*.py")}
