# The type stubs the build writes beside the module (python/stubgen.py -> <build>/python/lvla-stubs):
# they are those of the module as built now; they name every public class, function, method and
# property of the module and nothing else (compared here by name, and by mypy's stubtest); the
# signature reader is checked on pybind11's forms, since stubtest cannot compare the parameters of
# pybind11 functions (they carry no runtime signature); and the Python examples type-check
# against the stubs, which report a wrong argument type and an unknown method.
import ast
import inspect
import os
import pathlib
import re
import shutil
import subprocess
import sys

import pytest

import lvla

ROOT = pathlib.Path(__file__).resolve().parents[2]
STUBS = pathlib.Path(lvla.__file__).resolve().parent / "lvla-stubs"
EXAMPLES = ROOT / "examples" / "python"
sys.path.insert(0, str(ROOT / "python"))
import stubgen  # noqa: E402


def mypy_tree(tmp_path):
    """The stubs as the package `lvla` under tmp_path (what MYPYPATH reads), and mypy's environment."""
    assert (STUBS / "__init__.pyi").is_file(), f"the build wrote no stubs at {STUBS}"
    shutil.copytree(STUBS, tmp_path / "stubs" / "lvla")
    here = str(pathlib.Path(lvla.__file__).resolve().parent)  # the module itself, whatever the cwd
    env = dict(os.environ, MYPYPATH=str(tmp_path / "stubs"),
               PYTHONPATH=os.pathsep.join([here] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
    return env


def run_mypy(tmp_path, *args):
    """mypy on args with the stubs as the package `lvla` (no cache, no config file)."""
    return subprocess.run([sys.executable, "-m", "mypy", "--no-incremental", "--cache-dir", os.devnull,
                           "--config-file", os.devnull, *args], cwd=tmp_path, env=mypy_tree(tmp_path),
                          capture_output=True, text=True, timeout=600)


def test_every_submodule_has_its_stub():
    for name in stubgen.SUBMODULES:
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


def stub_names(path):
    """{name: set of member names} of a stub file's classes, and its top-level names under ''."""
    tree = ast.parse(path.read_text())
    out = {"": set()}
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            out[""].add(node.name)
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            out[""].add(node.target.id)
        if isinstance(node, ast.ClassDef):
            members = set()
            for m in node.body:
                if isinstance(m, ast.FunctionDef):
                    members.add(m.name)
                elif isinstance(m, ast.AnnAssign) and isinstance(m.target, ast.Name):
                    members.add(m.target.id)
            out[node.name] = members
    return out


@pytest.mark.parametrize("mod", [lvla, lvla.sim, lvla.lora, lvla.lifelong], ids=lambda m: m.__name__)
def test_the_stubs_name_what_the_module_has(mod):
    stub = STUBS / ("__init__.pyi" if mod is lvla else mod.__name__.split(".")[1] + ".pyi")
    names = stub_names(stub)
    public = {n for n in dir(mod) if not n.startswith("_") and not inspect.ismodule(getattr(mod, n))}
    assert names[""] - {"__version__"} == public
    for n in public:
        cls = getattr(mod, n)
        if not inspect.isclass(cls) or issubclass(cls, BaseException):
            continue
        members = {k for k in cls.__dict__ if (not k.startswith("_") or k in stubgen.DUNDERS)
                   and type(cls.__dict__[k]).__name__ != "wrapper_descriptor"}
        if cls.__dict__.get("__hash__", 0) is None:
            members.add("__hash__")
        assert names[n] == members, f"{mod.__name__}.{n}"


def test_stubtest_finds_the_stubs_consistent_with_the_module(tmp_path):
    env = mypy_tree(tmp_path)
    r = subprocess.run([sys.executable, "-m", "mypy.stubtest", "lvla", "--mypy-config-file", os.devnull],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    # Expected, and only these: pybind11 classes have pybind11's metaclass, which stubs do not
    # spell; a class without a bound constructor keeps object's __init__ at runtime.
    errors = re.findall(r"^error: (\S+) (.*)$", r.stdout, re.M)
    assert errors, r.stdout + r.stderr  # (stubtest ran and reported the metaclasses)
    for path, what in errors:
        assert re.fullmatch(r"lvla(\.\w+)+", path), r.stdout
        obj = lvla
        for part in path.split(".")[1:]:
            obj = getattr(obj, part, None)
        assert obj is not None, f"{path} {what}\n{r.stdout}"
        if what == "is inconsistent, metaclass differs":
            assert inspect.isclass(obj) and type(obj).__name__ == "pybind11_type", f"{path}\n{r.stdout}"
        else:
            assert path.endswith(".__init__") and type(obj).__name__ == "wrapper_descriptor" and \
                "stub does not have *args argument" in what, f"{path} {what}\n{r.stdout}"


@pytest.mark.parametrize("line,params,ret", [
    ("f(self: lvla.sim.Env, a: int, b: str = 'x, y', *, c: Dict[str, List[int]] = {'a': [1, 2]}) -> None",
     ["self", "a: int", "b: str = ...", "*", "c: typing.Dict[str, typing.List[int]] = ..."], "None"),
    ("g(x: numpy.ndarray[numpy.float32[m, n], flags.writeable, flags.c_contiguous], /, *args, **kwargs) -> lvla.sim.Env",
     ["x: numpy.typing.NDArray[numpy.float32]", "/", "*args", "**kwargs"], "Env"),
    ("h(m: numpy.ndarray[bool], d: str = 'it\\'s, quoted', e: Optional[lvla.Rng] = None) -> Tuple[int, float]",
     ["m: numpy.typing.NDArray[numpy.bool_]", "d: str = ...", "e: typing.Optional[lvla.Rng] = ..."],
     "typing.Tuple[int, float]"),
    ("k(cb: Callable[[int, str], bool], h: handle, o: object, p: os.PathLike)",
     ["cb: typing.Callable[[int, str], bool]", "h: typing.Any", "o: typing.Any", "p: os.PathLike"], "typing.Any"),
])
def test_the_signature_reader_on_pybind11s_forms(line, params, ret):
    assert stubgen.parse_signature(line, "lvla.sim") == (params, ret)


def test_overloads_become_typing_overloads():
    def f():
        pass
    f.__doc__ = ("f(*args, **kwargs)\nOverloaded function.\n\n1. f(self: lvla.Rng, a: int) -> int\n\nOne.\n\n"
                 "2. f(self: lvla.Rng, a: str) -> str\n\nTwo.\n")
    out = stubgen.function_stub("f", f, "lvla", "    ")
    assert out.count("@typing.overload") == 2
    assert "def f(self, a: int) -> int: ..." in out and "def f(self, a: str) -> str: ..." in out


def test_the_examples_type_check_against_the_stubs(tmp_path):
    files = sorted(str(p) for p in EXAMPLES.glob("*.py"))
    assert files
    r = run_mypy(tmp_path, "--check-untyped-defs", *files)
    assert r.returncode == 0, r.stdout + r.stderr


def test_a_misuse_is_caught_by_the_stubs(tmp_path):
    # the check has teeth: a wrong argument type and an unknown method are type errors
    bad = tmp_path / "bad.py"
    bad.write_text("import lvla\n"
                   "env = lvla.sim.Env('open_drawer', image_size='64')\n"
                   "lvla.Policy('x').act_chunk()\n"
                   "with lvla.sim.Env('open_drawer') as e:\n"
                   "    e.no_such_method()\n")
    r = run_mypy(tmp_path, str(bad))
    assert r.returncode == 1, r.stdout + r.stderr
    assert 'Argument "image_size" to "Env" has incompatible type "str"; expected "int"' in r.stdout, r.stdout
    assert '"Policy" has no attribute "act_chunk"' in r.stdout, r.stdout
    assert '"Env" has no attribute "no_such_method"' in r.stdout, r.stdout  # __enter__ gives the Env
