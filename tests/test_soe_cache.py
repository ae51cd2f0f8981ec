"""The on-disk SOE table cache (fractional/tablecache.py): a table read back has the bits of a
fresh build, and a file that is not exactly the one asked for is never used."""
import hashlib
import subprocess
import sys

import numpy as np
import pytest

from fosmc_sitl.fractional import soe, tablecache

# (mu, h, horizon, tol): the plant's order, a controller operator's, the 1 < mu < 2 kernel
# (stored as its mu - 1 exponentials with the linear flag) and a short horizon
TABLES = [(0.6, 0.016, 600.6, 1e-9), (0.4, 0.016, 600.6, 1e-6), (0.8, 0.016, 60.06, 1e-6),
          (1.3, 0.016, 30.03, 1e-6)]


def _bits(table):
    return (table.lam.tobytes(), table.w.tobytes(), table.linear, table.max_rel_error,
            table.lam.shape)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty cache folder of this test's own, and no table remembered in this process."""
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    soe._table.cache_clear()
    yield tmp_path / "fosmc_sitl_tables"
    soe._table.cache_clear()


def _files(folder):
    return sorted(p for p in folder.glob("*.tbl"))


def _from_disk_only(monkeypatch):
    """Make building fail, so that a table returned can only have come from a file."""
    def no_build(*args):
        raise AssertionError(f"built {args} instead of reading it")
    monkeypatch.setattr(soe, "_build", no_build)


@pytest.mark.parametrize("args", TABLES)
def test_a_table_read_back_has_the_bits_of_a_fresh_build(cache, monkeypatch, args):
    fresh = soe._build(*args)
    first = soe.soe_table(*args)          # builds and stores
    assert len(_files(cache)) == 1
    soe._table.cache_clear()              # as the next process: only the file remembers
    _from_disk_only(monkeypatch)
    read = soe.soe_table(*args)
    assert _bits(read) == _bits(fresh) == _bits(first)
    assert not read.lam.flags.writeable and not read.w.flags.writeable


def test_each_argument_bit_makes_its_own_file(cache):
    mu = 0.6
    soe.soe_table(mu, 0.016, 60.06, 1e-6)
    soe.soe_table(np.nextafter(mu, 1.0), 0.016, 60.06, 1e-6)
    soe.soe_table(mu, 0.016, 60.06, 1e-7)
    assert len(_files(cache)) == 3


def test_a_file_of_another_key_is_never_used(cache, monkeypatch):
    """A file under the name of the key asked for, holding another key's table (another
    order; or the same one built by other code), is refused and replaced by a fresh build."""
    args, other = (0.6, 0.016, 60.06, 1e-6), (0.7, 0.016, 60.06, 1e-6)
    soe.soe_table(*other)
    [wrong] = _files(cache)
    soe._table.cache_clear()
    name = tablecache._name(tablecache._encode_key(soe._cache_key(*args)))
    (cache / name).write_bytes(wrong.read_bytes())
    assert _bits(soe.soe_table(*args)) == _bits(soe._build(*args))
    key = soe._cache_key(*args)
    stale = dict(key, code="0" * 64)      # what an edited soe.py would have stored
    tablecache.store(stale, [np.ones(3), np.ones(3), np.array([0.0, 0.0])])
    assert tablecache.load(stale) is not None and tablecache.load(key)[0].size != 3
    soe._table.cache_clear()
    assert _bits(soe.soe_table(*args)) == _bits(soe._build(*args))


def test_the_key_names_the_code_and_the_numerical_environment():
    key = soe._cache_key(0.6, 0.016, 60.06, 1e-6)
    with open(soe.__file__, "rb") as f:
        assert key["code"] == hashlib.sha256(f.read()).hexdigest()
    env = key["env"]
    assert env["numpy"] == np.__version__ and env["python"] == sys.version
    assert {"scipy", "libc", "cpu", "cpu_features", "machine"} <= set(env)
    assert key["args"] == [0.6.hex(), 0.016.hex(), 60.06.hex(), 1e-6.hex()]


@pytest.mark.parametrize("damage", ["truncated", "flipped", "empty", "garbage"])
def test_a_damaged_file_is_ignored_and_replaced(cache, damage):
    args = (0.6, 0.016, 60.06, 1e-6)
    fresh = soe.soe_table(*args)
    [path] = _files(cache)
    data = bytearray(path.read_bytes())
    if damage == "truncated":
        data = data[: len(data) // 2]
    elif damage == "flipped":
        data[len(data) - tablecache._DIGEST - 40] ^= 0x01  # a bit of the last weight
    elif damage == "empty":
        data = b""
    else:
        data = bytes(range(256)) * 8
    path.write_bytes(bytes(data))
    soe._table.cache_clear()
    assert _bits(soe.soe_table(*args)) == _bits(fresh)
    assert tablecache.load(soe._cache_key(*args)) is not None  # rewritten sound


def test_an_unwritable_cache_folder_means_building(tmp_path, monkeypatch):
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("a file where the cache folder would be")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(blocker))
    soe._table.cache_clear()
    try:
        args = (0.6, 0.016, 60.06, 1e-6)
        assert _bits(soe.soe_table(*args)) == _bits(soe._build(*args))
        assert tablecache.store({"k": 1}, [np.ones(2)]) is None
    finally:
        soe._table.cache_clear()
    assert blocker.read_text() == "a file where the cache folder would be"


def test_a_warm_process_builds_no_table_and_imports_no_scipy_linalg():
    """What the cache is for: the next process that sets up a loop reads its four tables and,
    with cli's start-up (startup.light_blas_check), loads the flight loop without
    scipy.linalg (the suite's own cache folders: numba's cache there is warm)."""
    code = ("import sys; from fosmc_sitl.startup import light_blas_check; light_blas_check(); "
            "from fosmc_sitl.fractional import soe; from fosmc_sitl.sim import ClosedLoop; "
            "from fosmc_sitl.scenarios import scenario_config; "
            "built = []; b = soe._build; soe._build = lambda *a: built.append(a) or b(*a); "
            "ClosedLoop(scenario_config('spiral', duration=600.0)).step(1); "
            "print(len(built), 'scipy.linalg' in sys.modules)")
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           timeout=600, check=True).stdout.split()
            for _ in range(2)]
    assert runs[1] == ["0", "False"]
