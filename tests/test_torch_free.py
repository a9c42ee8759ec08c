"""A torch-free install explains itself: every agopp-* command answers --version and --help, and
the commands that need torch say so in one line, exit 2. Each entry point of pyproject.toml runs
in a subprocess where `import torch` fails as it does without torch (a `torch` package on
PYTHONPATH that raises ModuleNotFoundError), whether or not torch is installed."""

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from agopp.runtime.console import package_version
from agopp.runtime.model_files import SAMPLE_DIR

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
NEEDS_TORCH = {
    "agopp-train": ["--data", str(SAMPLE_DIR), "--out", "RUN"],
    "agopp-average": ["a.pth", "b.pth", "--out", "c.pth"],
    "agopp-export": ["model.pth", "--out", "MODEL"],
}


@pytest.fixture(scope="module")
def no_torch(tmp_path_factory):
    shim = tmp_path_factory.mktemp("no_torch")
    (shim / "torch").mkdir()
    (shim / "torch" / "__init__.py").write_text(
        'raise ModuleNotFoundError("No module named \'torch\'", name="torch")\n')
    return shim


def run_entry(name, args, shim, cwd):
    """The console script `name` as pip installs it: its module's function with sys.argv set."""
    module, func = SCRIPTS[name].split(":")
    code = (f"import sys; sys.argv = {[name, *args]!r}; import importlib; "
            f"sys.exit(getattr(importlib.import_module({module!r}), {func!r})())")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=cwd, timeout=120,
                          env={"PATH": "/usr/bin:/bin", "HOME": str(cwd),
                               "PYTHONPATH": os.pathsep.join([str(shim), *filter(None, [os.environ.get("PYTHONPATH")])]),
                               **{k: os.environ[k] for k in ("NUMBA_CACHE_DIR",) if k in os.environ}})


def test_the_shim_hides_torch(no_torch, tmp_path):
    r = subprocess.run([sys.executable, "-c", "import torch"], capture_output=True, text=True,
                       env={"PYTHONPATH": str(no_torch)})
    assert r.returncode == 1 and "ModuleNotFoundError: No module named 'torch'" in r.stderr


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_version_and_help_without_torch(name, no_torch, tmp_path):
    r = run_entry(name, ["--version"], no_torch, tmp_path)
    assert (r.returncode, r.stdout, r.stderr) == (0, f"{name} {package_version()}\n", "")
    assert package_version()[0].isdigit()  # the installed metadata's, e.g. 0.1.0
    r = run_entry(name, ["--help"], no_torch, tmp_path)
    assert r.returncode == 0 and r.stdout.startswith(f"usage: {name}") and r.stderr == ""


@pytest.mark.parametrize("name", sorted(NEEDS_TORCH))
def test_torch_commands_say_what_to_install(name, no_torch, tmp_path):
    r = run_entry(name, NEEDS_TORCH[name], no_torch, tmp_path)
    assert (r.returncode, r.stdout) == (2, "")
    assert r.stderr == f"error: {name} needs PyTorch: pip install 'agopp[train]'\n"
    assert not any(tmp_path.iterdir())  # nothing written


def test_eval_model_without_torch_one_line_and_pred_still_scores(no_torch, tmp_path):
    r = run_entry("agopp-eval", ["--data", str(SAMPLE_DIR), "--split", "val", "--model"], no_torch, tmp_path)
    assert (r.returncode, r.stderr) == (2, "error: agopp-eval --model needs PyTorch: pip install 'agopp[train]'\n")
    # scoring files needs no torch: the labels scored as predictions (a 16th field, the score, added)
    pred = tmp_path / "pred"
    pred.mkdir()
    for label in (SAMPLE_DIR / "training" / "label_2").glob("*.txt"):
        lines = [ln + " 1.0" for ln in label.read_text().splitlines() if ln.strip()]
        (pred / label.name).write_text("\n".join(lines) + "\n" if lines else "")
    r = run_entry("agopp-eval", ["--data", str(SAMPLE_DIR), "--split", "val", "--pred", str(pred), "--quiet",
                                 "--json", "-"], no_torch, tmp_path)
    assert r.returncode == 0, r.stderr
    assert '"mAP"' in r.stdout
