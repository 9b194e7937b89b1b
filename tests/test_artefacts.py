import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from stages import artefacts as A
from stages.errors import GnnnavError
from tests.conftest import box_ring, room


def test_maps_round_trip_with_provenance(tmp_path):
    m = room([box_ring(10, 10, 50, 60), box_ring(100, 100, 120, 200)])
    src = tmp_path / "src.txt"
    src.write_text("input")
    A.write_maps(tmp_path / "m.h5", [m], "abc", {"source": str(src)})
    (back,) = A.read_maps(tmp_path / "m.h5")
    assert back.map_id == "000000" and back.width == 300 and back.kind == "imported"
    assert all(np.array_equal(a, b) for a, b in zip(back.obstacles, m.obstacles))
    with h5py.File(tmp_path / "m.h5") as f:
        assert f.attrs["schema"] == "gnnnav/maps" and f.attrs["schema_version"] == 1
        assert f.attrs["config_sha256"] == "abc"
        assert json.loads(f.attrs["inputs"]) == {"source": A.sha256_file(src)}
        assert f["maps/000000/obstacle_offsets"][()].tolist() == [0, 4, 8]
        assert f["maps/000000/obstacle_offsets"].dtype == np.int64
        assert f.attrs["numpy_simd"] == A.io.numpy_simd()


def _simd_of_a_fresh_process(env: dict) -> list[str]:
    code = "import stages, numpy; from stages.artefacts.io import numpy_simd; print(numpy_simd())"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return out.stdout.split()


def test_numpy_is_pinned_to_its_avx2_kernels_unless_the_user_says_otherwise():
    """Car episodes differ in their last bits between numpy's AVX2 and AVX-512 kernels (stages/__init__.py)."""
    from numpy._core._multiarray_umath import __cpu_features__

    env = {k: v for k, v in os.environ.items() if k != "NPY_DISABLE_CPU_FEATURES"}
    pinned = _simd_of_a_fresh_process(env)
    assert not any(t.startswith(("X86_V4", "AVX512")) for t in pinned)
    assert pinned == (["X86_V3"] if __cpu_features__.get("X86_V3") else ["baseline"])
    native = _simd_of_a_fresh_process(env | {"NPY_DISABLE_CPU_FEATURES": ""})
    assert set(pinned) <= set(native) or pinned == ["baseline"]
    cpuinfo = Path("/proc/cpuinfo")  # this process is pinned too (tests/conftest.py): ask the CPU itself
    if cpuinfo.exists():
        assert ("X86_V4" in native) == ("avx512f" in cpuinfo.read_text().split())


def test_foreign_maps_file_written_with_plain_h5py(tmp_path):
    """Another tool: no provenance, a clockwise ring with its closing vertex repeated."""
    p = tmp_path / "foreign.h5"
    cw = np.array([[10, 10], [10, 50], [50, 50], [50, 10], [10, 10]], float)
    with h5py.File(p, "w") as f:
        f.attrs["schema"] = "gnnnav/maps"
        f.attrs["schema_version"] = 1
        g = f.create_group("maps/000007")
        g.attrs.update({"width": 100.0, "height": 80.0, "kind": "imported", "seed": 0})
        g["obstacle_vertices"] = cw
        g["obstacle_offsets"] = np.array([0, 5])
    (m,) = A.read_maps(p)
    assert m.map_id == "000007" and len(m.obstacles[0]) == 4
    from stages.geometry.polygons import ring_area

    assert ring_area(m.obstacles[0]) > 0  # normalized to counter-clockwise


def test_wrong_schema_names_the_regenerating_command(tmp_path):
    m = room([box_ring(10, 10, 50, 60)])
    A.write_maps(tmp_path / "m.h5", [m], "x")
    with pytest.raises(GnnnavError, match="expected 'gnnnav/routers'.*gnnnav routers build"):
        A.read_routers(tmp_path / "m.h5")
    with h5py.File(tmp_path / "m.h5", "a") as f:
        f.attrs["schema_version"] = 99
    with pytest.raises(GnnnavError, match="schema_version is 99.*gnnnav maps generate"):
        A.read_maps(tmp_path / "m.h5")


def test_missing_corrupt_and_truncated_files(tmp_path):
    with pytest.raises(GnnnavError, match="no such file.*gnnnav maps generate"):
        A.read_maps(tmp_path / "absent.h5")
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"definitely not hdf5" * 100)
    with pytest.raises(GnnnavError, match="not a readable HDF5"):
        A.read_maps(junk)
    good = tmp_path / "good.h5"
    A.write_maps(good, [room([box_ring(10, 10, 50, 60)])], "x")
    cut = tmp_path / "cut.h5"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(GnnnavError, match="cut.h5"):
        A.read_maps(cut)


def test_bad_layout_and_degenerate_polygons(tmp_path):
    def make(verts, offsets, **attrs):
        p = tmp_path / "bad.h5"
        with h5py.File(p, "w") as f:
            f.attrs.update({"schema": "gnnnav/maps", "schema_version": 1})
            g = f.create_group("maps/000000")
            g.attrs.update({"width": 100.0, "height": 100.0, "kind": "imported", **attrs})
            g["obstacle_vertices"] = np.asarray(verts, float)
            g["obstacle_offsets"] = np.asarray(offsets)
        return p

    with pytest.raises(GnnnavError, match="offsets must start at 0 and end at 4"):
        A.read_maps(make(box_ring(1, 1, 5, 5), [0, 3]))
    with pytest.raises(GnnnavError, match="obstacle 0: degenerate polygon with 2 vertices"):
        A.read_maps(make([[1, 1], [2, 2]], [0, 2]))
    with pytest.raises(GnnnavError, match="obstacle 0: invalid polygon"):
        A.read_maps(make([[0, 0], [10, 10], [10, 0], [0, 10]], [0, 4]))  # bow tie
    with pytest.raises(GnnnavError, match="'width' must be a positive number"):
        A.read_maps(make(box_ring(1, 1, 5, 5), [0, 4], width=-3.0))


def test_failed_write_leaves_nothing(tmp_path):
    out = tmp_path / "out.h5"

    class Boom(RuntimeError):
        pass

    with pytest.raises(Boom):
        with A.atomic_h5(out, A.MAPS, "x", {}) as f:
            f.create_group("maps")
            raise Boom()
    assert list(tmp_path.iterdir()) == []
