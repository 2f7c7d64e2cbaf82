# Shared fixtures of the Python module's tests. ctest sets PYTHONPATH to the build tree's module,
# LVLA_DATA_DIR to the shipped checkpoints and LVLA_CHUNK_REF to the C++ reference program.
import os
import pathlib

import pytest

import lvla

DATA_DIR = pathlib.Path(os.environ.get("LVLA_DATA_DIR", pathlib.Path(__file__).resolve().parents[2] / "data"))


@pytest.fixture(scope="session")
def backbone_path():
    path = DATA_DIR / "backbone.safetensors"
    assert path.is_file(), f"the shipped backbone is missing: {path}"
    return str(path)


@pytest.fixture(scope="session")
def policy(backbone_path):
    return lvla.Policy(backbone_path)


@pytest.fixture
def corrupt_file(tmp_path):
    path = tmp_path / "corrupt.bin"
    path.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json at all" + bytes(range(256)))
    return str(path)


def python_runs_during(call):
    """How many Python loop iterations the calling thread makes while `call` runs on another
    thread: thousands when `call` releases the GIL, next to none when it holds it throughout."""
    import threading

    inside = threading.Event()
    done = threading.Event()

    def work():
        inside.set()
        try:
            call()
        finally:
            done.set()

    t = threading.Thread(target=work)
    t.start()
    inside.wait()
    count = 0
    while not done.is_set():
        count += 1
    t.join()
    return count
