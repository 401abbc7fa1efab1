import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_clean():
    p = subprocess.run([sys.executable, "-m", "ruff", "check", str(ROOT)], capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr


def test_only_viz_imports_rerun_and_libraries_do_not_import_the_shell():
    for pkg in ("mapping", "planning", "perception", "viz", "ans_debit"):
        for f in (ROOT / pkg).rglob("*.py"):
            text = f.read_text()
            if pkg != "viz":
                assert "import rerun" not in text, f
            if pkg in ("mapping", "planning", "perception"):
                assert "from ans_debit" not in text and "import ans_debit" not in text, f
