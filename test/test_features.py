"""Feature ranges and clipping (features.FeatureRanges): in range unchanged, out of range clipped."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scene_decider.features import (
    CLIPPED_FEATURES,
    FeatureConfig,
    FeatureRangeError,
    FeatureRanges,
    SceneFeatures,
    scene_features,
    sumo_training_ranges,
)
from scene_decider.scene import EgoState, Lane, Scene, Vehicle, VehicleClass


def scene(d_end=None, speed=9.0, length=4.5, d_start=0.0, ego_speed=8.0):
    ego = EgoState(s=0.0, lane_index=1, speed=ego_speed, desired_speed=10.0)
    vehicles = (Vehicle("a", VehicleClass.CAR, 20.0, 1, speed, length), Vehicle("b", VehicleClass.CAR, 20.0, 2, 5.0, 4.0),
                Vehicle("c", VehicleClass.TRUCK, -30.0, 0, 3.0, 12.0))
    lanes = (Lane(0, True), Lane(1, True, distance_to_end=d_end), Lane(2, True),
             Lane(3, False, distance_to_start=d_start))
    return Scene(stamp=0.0, ego=ego, vehicles=vehicles, lanes=lanes)


def test_sumo_ranges_follow_the_scenario_and_the_feature_config():
    r = sumo_training_ranges("fast_lanes")
    d = r.to_dict()
    assert d["vehicle"]["dr"] == [-1.0, 1.0] and d["vehicle"]["dv"] == pytest.approx([-1.0, 1.2])
    assert d["vehicle"]["dl"] == [-3.0, 3.0] and d["lane"]["d_end"] == [0.0, 1.0]
    assert d["lane"]["d_start"] == pytest.approx([0.0, 0.2]) and d["vehicle"]["length"] == pytest.approx([0.2, 1.45])
    assert sumo_training_ranges("highway").to_dict()["vehicle"]["dl"] == [-2.0, 2.0]
    wide = sumo_training_ranges("highway", FeatureConfig(v_allowed=20.0, unknown_distance_km=2.0)).to_dict()
    assert wide["vehicle"]["dv"] == pytest.approx([-0.5, 0.6]) and wide["lane"]["d_end"] == [0.0, 2.0]
    with pytest.raises(FeatureRangeError, match="scenario"):
        sumo_training_ranges("recorded")


def test_in_range_features_pass_bit_for_bit():
    r = sumo_training_ranges("fast_lanes")
    for s in (scene(), scene(d_end=350.0, speed=12.0, length=14.5, d_start=199.0, ego_speed=10.0)):
        f = scene_features(s)
        c = r.clip(f)
        for a, b in zip(f, c):
            assert a.dtype == b.dtype == np.float32
            np.testing.assert_array_equal(a, b)
        assert r.out_of_range(f) == 0 and r.outside(f) == {}


def test_out_of_range_scenes_equal_their_clipped_versions():
    r = sumo_training_ranges("fast_lanes")
    far = scene(d_end=9000.0, speed=30.0, length=18.0, d_start=500.0)
    near = scene(d_end=1000.0, speed=20.0, length=14.5, d_start=200.0)  # dv = 1.2, the top of the range
    f_far = scene_features(far)
    assert r.out_of_range(f_far) == 4  # d_end, d_start, dv and length of "a"
    assert r.outside(f_far) == {"vehicle dv": 1, "vehicle length": 1, "lane d_start": 1, "lane d_end": 1}
    c_far, c_near = r.clip(f_far), r.clip(scene_features(near))
    for a, b in zip(c_far, c_near):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-6)
    # the ego faster than its desired speed: v_rel clipped to 1; dv of a vehicle 25 m/s slower than
    # the ego clipped to -1; the rows stay sorted (a clipped tie is re-sorted)
    fast = r.clip(scene_features(scene(speed=2.0, ego_speed=27.0)))
    assert fast.static[0] == 1.0 and fast.vehicles[:, 1].min() == -1.0
    rows = [tuple(x) for x in fast.vehicles]
    assert rows == sorted(rows)


def test_offsets_and_flags_are_not_clipped():
    r = sumo_training_ranges("highway")  # dl in [-2, 2]
    s = Scene(stamp=0.0, ego=EgoState(0.0, 0, 8.0, 10.0),
              vehicles=(Vehicle("far-left", VehicleClass.CAR, 10.0, 4, 8.0, 4.5),),
              lanes=tuple(Lane(i, True) for i in range(5)))
    f = scene_features(s)
    c = r.clip(f)
    assert c.vehicles[0, 2] == 4.0 and c.lanes[:, 3].tolist() == [0, 1, 2, 3, 4]
    assert set(CLIPPED_FEATURES["vehicle"]) == {"dr", "dv", "length"}


def test_ranges_round_trip_and_bad_records():
    f = scene_features(scene(d_end=300.0))
    r = FeatureRanges.of_arrays(f.vehicles, f.lanes, f.static[None], source="test")
    assert FeatureRanges.from_dict(r.to_dict()) == r and r.source == "test"
    assert r.to_dict()["lane"]["d_end"] == [pytest.approx(0.3), 1.0]
    empty = FeatureRanges.of_arrays(np.zeros((0, 4)), np.zeros((0, 4)), f.static[None], "no objects")
    assert empty.to_dict()["vehicle"]["dr"] == [0.0, 0.0]
    doc = r.to_dict()
    del doc["lane"]["d_end"]
    with pytest.raises(FeatureRangeError, match="d_end"):
        FeatureRanges.from_dict(doc)
    doc = r.to_dict()
    doc["vehicle"]["dv"] = [1.0, -1.0]
    with pytest.raises(FeatureRangeError, match="dv"):
        FeatureRanges.from_dict(doc)
    with pytest.raises(FeatureRangeError, match="static"):
        FeatureRanges.from_dict({"vehicle": r.to_dict()["vehicle"], "lane": r.to_dict()["lane"]})
    with pytest.raises(FeatureRangeError, match="pairs"):
        FeatureRanges(((0.0, 1.0),), r.lane, r.static)
    assert isinstance(r.clip(SceneFeatures(np.zeros((0, 4), np.float32), f.lanes, f.static)).vehicles, np.ndarray)


def test_sumo_ranges_contain_the_collected_data():
    from pathlib import Path

    from scene_decider.dataset import load_dataset

    path = Path(__file__).resolve().parent.parent / "data" / "fast_lanes"
    if not (path / "manifest.json").exists():
        pytest.skip("data/fast_lanes is not collected on this machine")
    ds = load_dataset(path)
    r = sumo_training_ranges("fast_lanes")
    for a, b in zip(r.clip(SceneFeatures(ds.veh, ds.lane, ds.static)), (ds.veh, ds.lane, ds.static)):
        np.testing.assert_array_equal(a, b)


_finite = dict(allow_nan=False, allow_infinity=False, width=32)


@settings(max_examples=200, deadline=None, derandomize=True, database=None)
@given(veh=st.lists(st.tuples(*[st.floats(-3, 3, **_finite)] * 4), max_size=6),
       lanes=st.lists(st.tuples(*[st.floats(-2, 2, **_finite)] * 4), max_size=4),
       static=st.tuples(*[st.floats(-1, 2, **_finite)] * 3))
def test_outside_counts_exactly_the_values_clip_changes(veh, lanes, static):
    """FeatureRanges.outside (what the decider reports on /diagnostics) names a feature exactly when
    clip changes some of its values, and counts them: checked per column against clip itself."""
    from scene_decider.features import LANE_FEATURES, STATIC_FEATURES, VEHICLE_FEATURES

    r = sumo_training_ranges("highway")
    v = np.array(veh, np.float32).reshape(-1, 4)
    f = SceneFeatures(v[np.lexsort(v.T[::-1])] if len(v) else v, np.array(lanes, np.float32).reshape(-1, 4),
                      np.array(static, np.float32))
    c = r.clip(f)
    expected = {}
    for group, a, b, names in (("vehicle", f.vehicles, c.vehicles, VEHICLE_FEATURES),
                               ("lane", f.lanes, c.lanes, LANE_FEATURES),
                               ("static", f.static.reshape(1, -1), c.static.reshape(1, -1), STATIC_FEATURES)):
        # vehicle rows may be re-sorted by clip: compare each column's sorted values
        changed = (np.sort(a, 0) != np.sort(b, 0)).sum(0) if group == "vehicle" else (a != b).sum(0)
        expected.update({f"{group} {n}": int(k) for n, k in zip(names, changed) if k})
    assert r.outside(f) == expected
    assert r.out_of_range(f) == sum(expected.values())
    # every feature against its range, the ones clip passes unchanged too (dl beyond the lanes, flags)
    every = {}
    for group, a, names in (("vehicle", f.vehicles, VEHICLE_FEATURES), ("lane", f.lanes, LANE_FEATURES),
                            ("static", f.static.reshape(1, -1), STATIC_FEATURES)):
        pairs = r.to_dict()[group]
        for i, n in enumerate(names):
            k = int(((a[:, i] < np.float32(pairs[n][0])) | (a[:, i] > np.float32(pairs[n][1]))).sum())
            if k:
                every[f"{group} {n}"] = k
    assert r.outside(f, clipped_only=False) == every
    assert all(every[k] == v for k, v in expected.items())


@pytest.mark.parametrize("field", ["d_max", "v_allowed", "length_scale", "unknown_distance_km"])
@pytest.mark.parametrize("value", [-80.0, 0.0, float("nan"), float("inf"), "80", True, None,
                                   pytest.param(10**400, id="10**400")])
def test_feature_config_refuses_values_that_are_no_positive_finite_number(field, value):
    with pytest.raises(ValueError, match=f"FeatureConfig.{field}"):
        FeatureConfig(**{field: value})


def test_feature_config_accepts_positive_numbers():
    assert FeatureConfig(d_max=60, v_allowed=np.float32(12.5)).d_max == 60
    assert FeatureConfig() == FeatureConfig(80.0, 10.0, 10.0, 1.0)


def test_feature_ranges_from_dict_refuses_unknown_keys_and_malformed_ranges():
    r = sumo_training_ranges("highway")
    for change, name in ((lambda d: d.update(bogus=1), "bogus"), (lambda d: d["lane"].update(extra=[0, 1]), "extra"),
                         (lambda d: d["vehicle"].update(dv=[-1.0, 0.0, 1.0]), "dv"),
                         (lambda d: d["vehicle"].update(dv=[False, True]), "dv"),
                         (lambda d: d["static"].update(v_rel=["0", "1"]), "v_rel"),
                         (lambda d: d["static"].update(v_rel=0.5), "v_rel"),
                         (lambda d: d.update(source=["x"]), "source")):
        doc = r.to_dict()
        change(doc)
        with pytest.raises(FeatureRangeError, match=name):
            FeatureRanges.from_dict(doc)
    assert FeatureRanges.from_dict(r.to_dict()) == r
