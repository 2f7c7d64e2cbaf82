# The type stubs the build writes beside the module (python/stubgen.py -> <build>/python/lvla-stubs):
# they are those of the module as built now; mypy's stubtest checks them against the module (every
# public class, function, method and property is in them and nothing else; pybind11 functions carry
# no runtime signature, so their parameters come from the docstrings' signatures, which the
# examples and a misuse check exercise); the Python examples type-check against them.
import inspect
import os
import pathlib
import shutil
import subprocess
import sys

import lvla

STUBS = pathlib.Path(lvla.__file__).resolve().parent / "lvla-stubs"
EXAMPLES = pathlib.Path(__file__).resolve().parents[2] / "examples" / "python"


def mypy_tree(tmp_path):
    """The stubs as the package `lvla` under tmp_path (what MYPYPATH reads), and mypy's environment."""
    assert (STUBS / "__init__.pyi").is_file(), f"the build wrote no stubs at {STUBS}"
    shutil.copytree(STUBS, tmp_path / "stubs" / "lvla")
    here = str(pathlib.Path(lvla.__file__).resolve().parent)  # the module itself, whatever the cwd
    env = dict(os.environ, MYPYPATH=str(tmp_path / "stubs"),
               PYTHONPATH=os.pathsep.join([here] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
    return env


def test_every_submodule_has_its_stub():
    for name in ("sim", "lora", "lifelong"):
        assert (STUBS / f"{name}.pyi").is_file()
        assert f"from . import {name} as {name}" in (STUBS / "__init__.pyi").read_text()
    # docstrings are kept: an editor shows the bindings' own help
    text = (STUBS / "__init__.pyi").read_text()
    assert "One action chunk (H, A) float32 for one observation." in text


def test_the_stubs_are_those_of_the_module_as_built(tmp_path):
    gen = pathlib.Path(__file__).resolve().parents[2] / "python" / "stubgen.py"
    subprocess.run([sys.executable, str(gen), str(STUBS.parent), str(tmp_path)], check=True, timeout=300)
    for f in sorted(STUBS.glob("*.pyi")):
        assert (tmp_path / "lvla-stubs" / f.name).read_text() == f.read_text(), f"{f} is stale: rebuild lvla_python"
    assert sorted(p.name for p in (tmp_path / "lvla-stubs").glob("*.pyi")) == sorted(p.name for p in STUBS.glob("*.pyi"))


def test_stubtest_finds_the_stubs_consistent_with_the_module(tmp_path):
    env = mypy_tree(tmp_path)
    # pybind11 classes have pybind11's metaclass, which stubs do not spell; a class without a
    # bound constructor keeps object's __init__ at runtime (its stub does too)
    allow = []
    for mod in (lvla, lvla.sim, lvla.lora, lvla.lifelong):
        for name, obj in vars(mod).items():
            if inspect.isclass(obj) and type(obj).__name__ == "pybind11_type":
                allow.append(f"{mod.__name__}.{name}")
                if type(obj.__dict__.get("__init__")).__name__ == "wrapper_descriptor":
                    allow.append(f"{mod.__name__}.{name}.__init__")
    (tmp_path / "allow.txt").write_text("\n".join(allow) + "\n")
    r = subprocess.run([sys.executable, "-m", "mypy.stubtest", "lvla", "--allowlist", str(tmp_path / "allow.txt"),
                        "--mypy-config-file", os.devnull], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr


def test_the_examples_type_check_against_the_stubs(tmp_path):
    env = mypy_tree(tmp_path)
    files = sorted(str(p) for p in EXAMPLES.glob("*.py"))
    assert files
    r = subprocess.run([sys.executable, "-m", "mypy", "--no-incremental", "--cache-dir", os.devnull,
                        "--check-untyped-defs", "--config-file", os.devnull, *files], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr


def test_a_misuse_is_caught_by_the_stubs(tmp_path):
    # the check has teeth: a wrong argument type and an unknown method are type errors
    env = mypy_tree(tmp_path)
    bad = tmp_path / "bad.py"
    bad.write_text("import lvla\n"
                   "env = lvla.sim.Env('open_drawer', image_size='64')\n"
                   "lvla.Policy('x').act_chunk()\n")
    r = subprocess.run([sys.executable, "-m", "mypy", "--no-incremental", "--cache-dir", os.devnull,
                        "--config-file", os.devnull, str(bad)], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 1, r.stdout + r.stderr
    assert 'Argument "image_size" to "Env" has incompatible type "str"; expected "int"' in r.stdout, r.stdout
    assert '"Policy" has no attribute "act_chunk"' in r.stdout, r.stdout
