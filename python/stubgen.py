#!/usr/bin/env python3
"""Writes the type stubs of the built `lvla` module: a PEP 561 stub-only package `lvla-stubs`
(__init__.pyi, sim.pyi, lora.pyi, lifelong.pyi) for type checkers and editors.

The stubs are read off the module itself: every function, method and property carries its
pybind11 signature as the first line of its docstring, and the rest of the docstring is kept.
The build runs this after each link of the module (python/CMakeLists.txt), so the stubs cannot
fall behind the bindings; tests/python/test_stubs.py checks them against the module.

Usage: stubgen.py MODULE_DIR OUT_DIR   (imports lvla from MODULE_DIR, writes OUT_DIR/lvla-stubs)
"""
import inspect
import os
import re
import sys
import tempfile

SUBMODULES = ("sim", "lora", "lifelong")
# pybind11's names for what Python has no type of its own
ANY_NAMES = {"handle": "typing.Any", "dtype": "numpy.dtype[typing.Any]", "object": "typing.Any", "capsule": "typing.Any", "args": "typing.Any",
             "kwargs": "typing.Any", "buffer": "typing.Any", "numpy.ndarray": "numpy.typing.NDArray[typing.Any]"}
TYPING_NAMES = ("List", "Dict", "Tuple", "Optional", "Union", "Callable", "Iterator", "Iterable", "Sequence",
                "Set", "Any")
# dunder methods worth a stub (the others are object's)
DUNDERS = ("__init__", "__call__", "__enter__", "__exit__", "__len__", "__getitem__", "__iter__", "__repr__", "__eq__",
           "__ne__")


class StubError(Exception):
    pass


def split_top(s, sep=","):
    """Splits s at the separators outside brackets and quotes."""
    out, depth, quote, cur, escaped = [], 0, None, "", False
    for c in s:
        if quote:
            cur += c
            if escaped:
                escaped = False
            elif c == "\\":
                escaped = True
            elif c == quote:
                quote = None
            continue
        if c in "'\"":
            quote = c
        elif c in "([{<":
            depth += 1
        elif c in ")]}>":
            depth -= 1
        if c == sep and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += c
    if cur.strip():
        out.append(cur)
    return [p.strip() for p in out]


def convert_type(t, here):
    """A pybind11 type name as a stub annotation; `here` is the dotted name of the module being written."""
    t = t.strip()

    def repl_array(m):
        return "numpy.typing.NDArray[%s]" % m.group(1)

    t = re.sub(r"numpy\.ndarray\[bool(?=[\[\],])", "numpy.ndarray[numpy.bool_", t)
    t = re.sub(r"numpy\.ndarray\[(numpy\.[a-z0-9_]+)(?:\[[^\]]*\])?(?:, flags\.[a-z_]+)*\]", repl_array, t)
    for name, repl in ANY_NAMES.items():
        t = re.sub(r"(?<![\w.])%s(?![\w.\[])" % re.escape(name), repl, t)
    for name in TYPING_NAMES:
        t = re.sub(r"(?<![\w.])%s\[" % name, "typing.%s[" % name, t)
    t = re.sub(r"(?<![\w.])Any(?![\w.\[])", "typing.Any", t)
    # the module's own classes by their short names
    t = re.sub(r"(?<![\w])%s\.([A-Z]\w*)(?![\w.])" % re.escape(here), r"\1", t)
    return t


def parse_signature(line, here):
    """'name(a: int, b: str = 'x', *, c: float = 1.0) -> int' -> (params, return annotation)."""
    m = re.match(r"^\s*(\w+)\((.*)\)\s*(?:->\s*(.+))?$", line)
    if not m:
        raise StubError("not a pybind11 signature: %r" % line)
    params = []
    for p in split_top(m.group(2)):
        if p in ("*", "/"):
            params.append(p)
            continue
        pm = re.match(r"^(\*{0,2}\w+)(?:\s*:\s*(.+?))?(\s*=\s*.+)?$", p)
        if not pm:
            raise StubError("cannot read the parameter %r of %r" % (p, line))
        name, ann, default = pm.group(1), pm.group(2), pm.group(3)
        if name == "self":
            params.append("self")
            continue
        s = name
        if ann:
            s += ": " + convert_type(split_top(ann, "=")[0], here)
        if default:
            s += " = ..."  # its repr may not be Python
        params.append(s)
    ret = convert_type(m.group(3), here) if m.group(3) else "typing.Any"  # pybind11 writes one when it knows
    return params, ret


def doc_parts(obj):
    """(signature lines, the docstring's prose) of a pybind11 function."""
    doc = inspect.getdoc(obj) or ""
    lines = doc.splitlines()
    # pybind11 writes an overloaded function as 'name(*args, **kwargs)', 'Overloaded function.',
    # then '1. name(...) -> ...' and its text, '2. ...'
    if any(l.strip() == "Overloaded function." for l in lines[:2]):
        sigs = [re.sub(r"^\d+\.\s*", "", l) for l in lines if re.match(r"^\d+\.\s+\w+\(", l)]
        return sigs, ""
    if not lines:
        raise StubError("%r has no docstring with a signature" % obj)
    return [lines[0]], "\n".join(lines[1:]).strip()


def docstring(text, indent):
    if not text:
        return ""
    text = text.replace("\\", "\\\\").replace('"""', '\\"\\"\\"')
    body = "\n".join((indent + l) if l.strip() else "" for l in text.splitlines())
    return '%s"""\n%s\n%s"""\n' % (indent, body, indent)


def function_stub(name, obj, here, indent="", static=False, cls_name=None):
    sigs, prose = doc_parts(obj)
    if name in ("__eq__", "__ne__"):
        sigs = sigs[:1]  # one plain (self, other: object) stands for all of them
    out = ""
    for sig in sigs:
        params, ret = parse_signature(sig, here)
        if name in ("__eq__", "__ne__"):
            params = ["self", "other: object"]  # object's signature, as type checkers require
        if name == "__enter__" and cls_name and ret == "typing.Any":
            ret = cls_name  # the bindings' context managers hand back themselves
        if static and params and params[0] == "self":
            params = params[1:]
        if len(sigs) > 1:
            out += indent + "@typing.overload\n"
        if static:
            out += indent + "@staticmethod\n"
        out += "%sdef %s(%s) -> %s:%s\n" % (indent, name, ", ".join(params), ret, "" if prose and len(sigs) == 1 else " ...")
        if prose and len(sigs) == 1:
            out += docstring(prose, indent + "    ")
    return out


def accessor_signature(name, fn, here):
    """(params, return) of a property's getter or setter, whose signature pybind11 writes without a
    name: '(arg0: lvla.X) -> T'."""
    sigs, prose = doc_parts(fn)
    sig = sigs[0] if sigs[0].lstrip().startswith(name) else name + sigs[0].strip()
    return parse_signature(sig, here), prose


def property_stub(name, prop, here, indent):
    (_, ret), prose = accessor_signature(name, prop.fget, here)
    prose = prose or (prop.__doc__ or "").strip()  # pybind11 puts a property's text on the property
    out = "%s@property\n%sdef %s(self) -> %s:%s\n" % (indent, indent, name, ret, "" if prose else " ...")
    out += docstring(prose, indent + "    ")
    if prop.fset is not None:
        (params, _), _ = accessor_signature(name, prop.fset, here)
        last = [q for q in params if q not in ("*", "/")][-1]  # (instance, value)
        value = last.split(":", 1)[1].split(" = ")[0].strip() if ":" in last else "typing.Any"
        out += "%s@%s.setter\n%sdef %s(self, value: %s) -> None: ...\n" % (indent, name, indent, name, value)
    return out


def class_stub(name, cls, here):
    bases = [b for b in cls.__bases__ if b.__name__ not in ("object", "pybind11_object")]
    base = "(%s)" % ", ".join(b.__name__ if b.__module__ == "builtins" else convert_type(b.__module__ + "." + b.__name__, here)
                              for b in bases) if bases else ""
    out = "class %s%s:\n" % (name, base)
    out += docstring(inspect.getdoc(cls) or "", "    ")
    body = ""
    if "__hash__" in cls.__dict__ and cls.__dict__["__hash__"] is None:  # __eq__ without __hash__: unhashable
        body += "    __hash__: typing.ClassVar[None]  # type: ignore[assignment]\n"
    for key, value in cls.__dict__.items():
        if key.startswith("_") and key not in DUNDERS:
            continue
        if isinstance(value, property):
            body += property_stub(key, value, here, "    ")
        elif isinstance(value, staticmethod):
            body += function_stub(key, value.__func__, here, "    ", static=True)
        elif type(value).__name__ == "instancemethod":
            body += function_stub(key, value.__func__, here, "    ", cls_name=name)
        elif type(value).__name__ == "wrapper_descriptor":
            continue  # object's own slot (no constructor bound)
        elif inspect.isbuiltin(value) or callable(value):
            body += function_stub(key, value, here, "    ")
        else:
            body += "    %s: %s\n" % (key, type(value).__name__)
    if not body and not cls.__doc__:
        body = "    ...\n"
    return out + body


def module_stub(mod, here, submodules=()):
    out = docstring(inspect.getdoc(mod) or here, "").replace('"""\n', '"""', 1)
    out += "import os\nimport typing\n\nimport numpy\nimport numpy.typing\n\nimport lvla\n"
    for s in submodules:
        out += "from . import %s as %s\n" % (s, s)
    out += "\n"
    for key in sorted(dir(mod)):
        if key.startswith("_") or key in submodules:
            if key == "__version__":
                out += "__version__: str\n\n"
            continue
        value = getattr(mod, key)
        if inspect.isclass(value) and issubclass(value, BaseException):
            base = value.__bases__[0].__name__
            out += "class %s(%s):\n%s    ...\n\n" % (key, base, docstring(inspect.getdoc(value) or "", "    "))
        elif inspect.isclass(value):
            out += class_stub(key, value, here) + "\n"
        elif inspect.isbuiltin(value):
            out += function_stub(key, value, here) + "\n"
        elif inspect.ismodule(value):
            continue
        else:
            out += "%s: %s\n\n" % (key, type(value).__name__)
    return out.rstrip() + "\n"


def write_atomic(path, text):
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path), prefix=".tmp-", suffix=".part")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)  # as open() would make it (mkstemp's 0600 keeps others out)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def main(argv):
    if len(argv) != 3:
        print(__doc__.strip().splitlines()[-1], file=sys.stderr)
        return 2
    sys.path.insert(0, argv[1])
    import lvla  # noqa: E402  (the module just built)

    out = os.path.join(argv[2], "lvla-stubs")
    os.makedirs(out, exist_ok=True)
    try:
        files = {"__init__.pyi": module_stub(lvla, "lvla", SUBMODULES)}
        for s in SUBMODULES:
            files[s + ".pyi"] = module_stub(getattr(lvla, s), "lvla." + s)
    except StubError as e:
        print("stubgen.py: %s" % e, file=sys.stderr)
        return 1
    for name, text in files.items():
        try:
            compile(text, name, "exec")  # a stub that is not Python fails the build here
        except SyntaxError as e:
            print("stubgen.py: the stub %s would not be Python at line %s: %r (a C++ type without a Python name "
                  "in a binding's signature?)" % (name, e.lineno, (e.text or "").strip()), file=sys.stderr)
            return 1
    for name, text in files.items():
        write_atomic(os.path.join(out, name), text)
    for old in os.listdir(out):  # stubs of submodules that are gone, temporaries of a killed run
        if (old.endswith(".pyi") and old not in files) or (old.startswith(".tmp-") and old.endswith(".part")):
            os.remove(os.path.join(out, old))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
