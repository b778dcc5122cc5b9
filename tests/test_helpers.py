"""The one copy of each helper: atomic writes, WGS84 <-> world frame."""

from __future__ import annotations

import os

import pytest

from fdm.atomic import atomic_write, atomic_write_text
from uav_errors import UsageError


def test_replaces_whole_file_with_the_usual_mode(tmp_path):
    target = tmp_path / "a.txt"
    target.write_text("old")
    assert atomic_write_text(target, "new\n") == target
    assert target.read_text() == "new\n"
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_a_failing_writer_leaves_the_old_file_and_no_temp(tmp_path):
    target = tmp_path / "b.bin"
    target.write_bytes(b"keep")

    def boom(fh):
        fh.write(b"half")
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError, match="disk on fire"):
        atomic_write(target, boom)
    assert target.read_bytes() == b"keep"
    assert [p.name for p in tmp_path.iterdir()] == ["b.bin"]


def test_missing_folder_is_a_usage_error_unless_asked_to_create_it(tmp_path):
    with pytest.raises(UsageError, match="does not exist"):
        atomic_write_text(tmp_path / "no" / "c.txt", "x")
    atomic_write_text(tmp_path / "yes" / "c.txt", "x", make_parents=True)
    assert (tmp_path / "yes" / "c.txt").read_text() == "x"


def test_one_frame_conversion_serves_scalars_and_arrays():
    import numpy as np

    from fdm.frames import geodetic_to_local, local_to_geodetic

    lat0, lon0 = 47.3769, 8.5417
    n, e = geodetic_to_local(47.3808848, 8.5353385, lat0, lon0)
    assert isinstance(n, float) and 400 < n < 480 and -520 < e < -440
    lat, lon = local_to_geodetic(n, e, lat0, lon0)
    assert abs(lat - 47.3808848) < 1e-10 and abs(lon - 8.5353385) < 1e-10
    rng = np.random.default_rng(0)
    nn, ee = rng.uniform(-1500, 1500, (2, 50))
    la, lo = local_to_geodetic(nn, ee, lat0, lon0)
    assert la.shape == (50,)
    for i in (0, 17, 49):  # the array form is the scalar form, elementwise
        assert (la[i], lo[i]) == local_to_geodetic(float(nn[i]), float(ee[i]), lat0, lon0)
    back_n, back_e = geodetic_to_local(la, lo, lat0, lon0)
    assert np.max(np.hypot(back_n - nn, back_e - ee)) < 1e-3
