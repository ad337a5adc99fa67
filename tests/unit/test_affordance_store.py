"""Experience store and lookup table: persistence across close/reopen, nearest retrieval."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from services.affordance.lookup import LookupEntry, LookupTable
from services.affordance.store import Experience, ExperienceStore


def _exp(kind: str = "guided", obj: str = "mug", success: bool = True) -> Experience:
    rng = np.random.default_rng(0)
    return Experience(kind=kind, object=obj, voxels=rng.random((50, 3), dtype=np.float32),
                      center=np.array([0.6, 0.0, 0.1]), touch_points=np.zeros((4, 3)),
                      trajectory=rng.random((30, 23)), success=success,
                      contacted=np.array([1, 2, 3]), region_offset=np.array([0.05, 0.0, 0.01]),
                      region_n=3, orientation_deg=60.0, meta={"seed": 4})


def test_store_roundtrip_and_reopen(tmp_path: Path) -> None:
    db = tmp_path / "a.sqlite"
    with ExperienceStore(db) as st:
        e = _exp()
        i1 = st.add(e)
        st.add(_exp(obj="pan", success=False))
        st.add(_exp(kind="self"))
        st.put_learner("scaffold", {"tau": 0.1, "p_h": np.ones(20) / 20})
    with ExperienceStore(db) as st:
        c = st.counts()
        assert c["total"] == 3 and c["success"] == 2 and c["failure"] == 1
        assert c["by_kind"]["guided"]["objects"]["pan"] == {"success": 0, "failure": 1}
        assert c["by_object"]["mug"]["success"] == 2
        back = st.get(i1)
        assert back is not None and back.orientation_deg == 60.0 and back.meta == {"seed": 4}
        assert np.array_equal(back.voxels, e.voxels) and back.voxels.dtype == np.float32
        assert np.array_equal(back.trajectory, e.trajectory)
        assert back.contacted.tolist() == [1, 2, 3]
        assert np.allclose(back.region_offset, e.region_offset)
        assert [x.id for x in st.load(["guided"], success=True)] == [i1]
        assert [r["object"] for r in st.list(objects=["pan"])] == ["pan"]
        assert st.get(999) is None
        assert st.learners()["scaffold"]["tau"] == 0.1


def test_store_migrates_the_issue2_table(tmp_path: Path) -> None:
    import sqlite3

    db = tmp_path / "old.sqlite"
    con = sqlite3.connect(db)
    con.execute("CREATE TABLE experiences (id INTEGER PRIMARY KEY AUTOINCREMENT, kind TEXT NOT"
                " NULL, object TEXT NOT NULL, success INTEGER NOT NULL, created REAL NOT NULL,"
                " body BLOB NOT NULL)")
    con.commit()
    con.close()
    with ExperienceStore(db) as st:
        st.add(_exp())
        assert st.counts()["total"] == 1


def test_lookup_nearest() -> None:
    t = LookupTable()
    for k, key in enumerate(([0.08, 0, 0], [0, 0.08, 0], [-0.08, 0, 0])):
        t.add(LookupEntry(k + 1, "mug", 90.0 * k, np.array(key), np.full((5, 23), k)))
    e, d = t.nearest(np.array([0.01, 0.07, 0.0]))
    assert e.experience_id == 2 and np.isclose(d, np.hypot(0.01, 0.01))
    back = LookupTable.from_dict(t.to_dict())
    assert back.nearest(np.array([-0.1, 0, 0]))[0].experience_id == 3
    try:
        LookupTable().nearest(np.zeros(3))
    except ValueError:
        pass
    else:
        raise AssertionError("empty table must refuse")


def test_lookup_weighs_the_handle_direction_over_the_region_height() -> None:
    """A region 5 deg from one key but 4 cm lower goes to it, not to a level key 20 deg off."""
    t = LookupTable()
    r = 0.06
    for k, (yaw, z) in enumerate(((150.0, 0.0), (165.0, -0.045))):
        a = np.radians(yaw)
        t.add(LookupEntry(k + 1, "mug", yaw, np.array([r * np.cos(a), r * np.sin(a), z]),
                          np.zeros((5, 23))))
    a = np.radians(170.0)
    e, d = t.nearest(np.array([r * np.cos(a), r * np.sin(a), -0.005]))
    assert e.experience_id == 2
    assert LookupTable(t.entries, z_weight=1.0).nearest(
        np.array([r * np.cos(a), r * np.sin(a), -0.005]))[0].experience_id == 1
