"""The engine's parts on their own: gate, initializer and rejection streaks, map areas, measurement log, batch,
odometry buffer, error states."""

import gtsam
import numpy as np
import pytest
from scipy.stats import chi2

from fusion import factors as F
from fusion.adapter import frame_key
from fusion.areas import MapAreas
from fusion.backend import Backend
from fusion.batch import batch_optimize, frame_marginals_map, link_consistent, marginals, segment_factors
from fusion.engine import default_conf
from fusion.gate import Gate, Measurement
from fusion.initializer import Initializer, Streaks, dead_reckoning, procrustes2d
from fusion.log import MeasurementLog, read_log, write_log
from fusion.odometry import OdometryBuffer
from fusion.states import ErrorStates
from pureacl.config import merge_strict


def _conf(**over):
    return merge_strict(default_conf, over)


# gate ---------------------------------------------------------------------------------------------
def test_gate_statistic_is_the_chi_square_of_the_innovation():
    gate = Gate(_conf(), map_offset=False, gps_bias=False)
    assert gate.threshold["visual"] == pytest.approx(chi2.ppf(0.999, 3))
    assert gate.threshold["gps"] == pytest.approx(chi2.ppf(0.999, 2))
    x = gtsam.Pose2(10.0, 5.0, 0.0)
    # GPS 2 m east of the estimate, 1 m sigma, a certain estimate: 4 (two sigma squared)
    d2 = gate.statistic("gps", x, np.zeros((3, 3)), np.array([12.0, 5.0]), np.eye(2))
    assert d2 == pytest.approx(4.0)
    assert gate.passes("gps", d2) and not gate.passes("gps", 100.0)
    assert Gate(_conf(gps={"gate": False}), False, False).passes("gps", 1e9)   # gate off: everything passes


def test_gate_sees_the_gps_bias_and_the_map_offset():
    gate = Gate(_conf(), map_offset=True, gps_bias=True)
    x = gtsam.Pose2(0.0, 0.0, 0.0)
    bias = (np.array([2.0, 0.0]), np.zeros((2, 2)))
    assert gate.statistic("gps", x, np.zeros((3, 3)), np.array([2.0, 0.0]), np.eye(2), bias) == pytest.approx(0.0)
    assert gate.state_key("gps", 4, 0) == F.gps_bias_key(4, 0) and gate.state_key("visual", 4) == F.map_offset_key(4)
    off = (np.array([1.0, -1.0]), np.zeros((2, 2)))     # the map shows the world shifted by the offset
    z = gtsam.Pose2(1.0, -1.0, 0.0)
    assert gate.statistic("visual", x, np.zeros((3, 3)), z, np.eye(3) * 0.01, off) == pytest.approx(0.0, abs=1e-12)
    assert Gate(_conf(), False, False).state_key("visual", 4) is None


def test_gate_factor_kinds():
    m = Measurement("visual", 0, 0.0, gtsam.Pose2(), np.eye(3))
    assert isinstance(Gate(_conf(), False, False).factor(m), gtsam.PriorFactorPose2)
    assert isinstance(Gate(_conf(), True, False).factor(m), gtsam.CustomFactor)
    g = Measurement("gps", 0, 0.0, np.zeros(2), np.eye(2), extra={"receiver": 0})
    assert isinstance(Gate(_conf(), False, False).factor(g), gtsam.PoseTranslationPrior2D)
    assert g.receiver == 0


# initializer --------------------------------------------------------------------------------------
def _straight(n: int, step: float = 2.0) -> dict:
    return {k: (gtsam.Pose2(step, 0.0, 0.0), np.eye(3) * 1e-4) for k in range(1, n)}


def test_dead_reckoning_and_procrustes():
    dr = dead_reckoning(_straight(5), 0, 5)
    assert [p.x() for p in dr] == pytest.approx([0, 2, 4, 6, 8])
    q = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
    R = np.array([[0.0, -1.0], [1.0, 0.0]])                    # 90 degrees
    theta, t = procrustes2d(q, q @ R.T + [3.0, 4.0])
    assert theta == pytest.approx(np.pi / 2) and t == pytest.approx([3.0, 4.0])


def test_initializer_from_gps_needs_span_and_fixes():
    conf = _conf()
    init = Initializer(conf["startup"], Gate(conf, False, False), MapAreas(conf["map_offset"]))
    dr = dead_reckoning(_straight(20), 0, 20)
    # the vehicle drives north in the map while dead reckoning says +x: yaw 90 degrees
    gps = [Measurement("gps", k, float(k), np.array([100.0, 50.0 + 2.0 * k]), np.eye(2)) for k in range(0, 20, 2)]
    assert init.find(gps[:2], dr, 0) is None                   # too few fixes
    T, cov = init.find(gps, dr, 0)
    assert (T.x(), T.y(), T.theta()) == pytest.approx((100.0, 50.0, np.pi / 2), abs=1e-9)
    assert cov.shape == (3, 3)


def test_initializer_from_agreeing_visual_fixes_and_a_gps_veto():
    conf = _conf()
    init = Initializer(conf["startup"], Gate(conf, False, False), MapAreas(conf["map_offset"]))
    dr = dead_reckoning(_straight(5), 0, 5)
    cov = np.diag([0.25, 0.25, 0.01])
    vis = [Measurement("visual", k, float(k), gtsam.Pose2(10.0 + 2.0 * k, 0.0, 0.0), cov) for k in (1, 3)]
    T, _ = init.find(vis, dr, 0)
    assert (T.x(), T.y()) == pytest.approx((10.0, 0.0))
    assert init.find(vis[:1], dr, 0) is None                   # one fix alone is no support
    far = [Measurement("gps", k, float(k), np.array([500.0, 500.0]), np.eye(2)) for k in range(3)]
    assert init.find(vis + far, dr, 0) is None                 # a majority of GPS fixes vetoes


def test_streaks_trigger_on_count_and_time():
    s = Streaks(default_conf["kidnap"])
    for i in range(20):
        s.rejected(Measurement("visual", i, 0.1 * i, gtsam.Pose2(), np.eye(3)))
    assert s.triggered() == (0.1 * 19 >= default_conf["kidnap"]["min_time_s"])
    s.rejected(Measurement("visual", 20, 3.0, gtsam.Pose2(), np.eye(3)))
    assert s.triggered() and len(s.measurements()) == 21
    s.rejected(Measurement("gps", 21, 3.0, np.zeros(2), np.eye(2)))
    s.accepted("visual")                                       # an accepted fix ends both runs
    assert not s.triggered() and s.measurements() == []


# map areas ----------------------------------------------------------------------------------------
def test_map_areas_cells_priors_and_unshift():
    a = MapAreas({"enabled": True, "prior_sigma_m": 1.0, "rw_sigma": 0.001, "area_m": 100.0,
                  "prior": [{"area": "0_0", "offset": [1.0, 2.0], "sigma": 0.5}]})
    assert a.area_of(gtsam.Pose2(50.0, 50.0, 0.0)) == "0_0" and a.area_of(gtsam.Pose2(-1.0, 150.0, 0.0)) == "-1_1"
    assert a.prior("0_0")[0] == pytest.approx([1.0, 2.0]) and a.prior("0_0")[1] == pytest.approx([0.5, 0.5])
    assert a.prior("5_5")[0] == pytest.approx([0.0, 0.0]) and a.prior("5_5")[1] == pytest.approx([1.0, 1.0])
    z = a.unshift(gtsam.Pose2(51.0, 52.0, 0.3))
    assert (z.x(), z.y(), z.theta()) == pytest.approx((50.0, 50.0, 0.3))
    off = MapAreas(default_conf["map_offset"])
    assert off.area_of(gtsam.Pose2(1e4, 1e4, 0.0)) == "all" and off.unshift(gtsam.Pose2(1.0, 2.0, 0.0)).x() == 1.0


# measurement log ----------------------------------------------------------------------------------
def test_log_round_trip(tmp_path):
    log = MeasurementLog({"lat": 1.0, "lon": 2.0, "alt": 3.0}, {"mode": "full"})
    log.append({"type": "frame", "stamp": 0.5, "key": 0})
    write_log(tmp_path / "m.jsonl", log.records())
    header, records = read_log(tmp_path / "m.jsonl")
    assert header["version"] == 1 and header["conf"] == {"mode": "full"} and records == [log.records()[1]]
    (tmp_path / "bad.jsonl").write_text('{"type": "frame", "stamp": 0}\n')
    with pytest.raises(ValueError):
        read_log(tmp_path / "bad.jsonl")


# batch --------------------------------------------------------------------------------------------
def _chain(n: int, jump: float = 0.0):
    """A prior on frame 0, odometry of 1 m along x, and a prior on frame n-1 (``jump`` m further on)."""
    g, v, kinds = gtsam.NonlinearFactorGraph(), gtsam.Values(), []
    g.add(F.prior_factor(0, gtsam.Pose2(), np.eye(3) * 1e-4))
    kinds.append("startup")
    for k in range(1, n):
        g.add(F.between_factor(k - 1, k, gtsam.Pose2(1.0, 0.0, 0.0), np.eye(3) * 1e-4))
        kinds.append("odom")
    g.add(F.prior_factor(n - 1, gtsam.Pose2(n - 1 + jump, 0.0, 0.0), np.eye(3) * 1e-4))
    kinds.append("visual")
    for k in range(n):
        v.insert(frame_key(k), gtsam.Pose2(0.9 * k, 0.1, 0.0))
    return g, v, kinds


def test_batch_optimize_marginals_and_segment_factors():
    g, v, kinds = _chain(5)
    values = batch_optimize(g, v)
    assert values.atPose2(frame_key(3)).x() == pytest.approx(3.0, abs=1e-6)
    covs = frame_marginals_map(marginals(g, values), values, [0, 4])
    assert covs.shape == (2, 3, 3) and np.all(np.linalg.eigvalsh(covs) > 0)
    # frames 2..4 only: no start-up prior (the visual fix pins the segment down), no factor on frame 1
    seg = segment_factors(g, kinds, 2, 5, min_fixes=5)
    assert seg.size() == 3
    assert segment_factors(g, kinds, 0, 2, min_fixes=5).size() == 2    # start-up prior kept: nothing else pins it


def _python_factor_problem(n: int):
    """A nonlinear chain with Python CustomFactors (GPS with a bias, robust), far from its optimum."""
    g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    rng = np.random.default_rng(3)
    g.add(F.prior_factor(0, gtsam.Pose2(), np.eye(3) * 1e-2))
    for k in range(n):
        v.insert(frame_key(k), gtsam.Pose2(k + rng.normal(0, 2.0), rng.normal(0, 2.0), rng.normal(0, 0.5)))
        v.insert(F.gps_bias_key(k), np.zeros(2))
        f = F.gps_bias_factor(k, 0, np.array([k * np.cos(0.1 * k), np.sin(0.3 * k)]), np.eye(2), "huber", 1.5)
        g.add(f)
        g.add(F.point_prior(F.gps_bias_key(k), [1.0, 1.0], np.zeros(2)))
        if k:
            g.add(gtsam.BetweenFactorPose2(frame_key(k - 1), frame_key(k), gtsam.Pose2(1.0, 0.0, 0.1),
                                           gtsam.noiseModel.Diagonal.Sigmas([0.1, 0.1, 0.02])))
    return g, v


def test_batch_optimize_reaches_gtsam_lm_optimum_with_python_factors():
    g, v = _python_factor_problem(40)
    p = gtsam.LevenbergMarquardtParams()
    p.setMaxIterations(100)
    p.setRelativeErrorTol(1e-14)
    p.setAbsoluteErrorTol(1e-14)
    ref = gtsam.LevenbergMarquardtOptimizer(g, v, p).optimize()
    ours = batch_optimize(g, v)
    assert g.error(ours) == pytest.approx(g.error(ref), rel=1e-9, abs=1e-9)
    assert g.error(ours) < 1e-2 * g.error(v)
    for k in range(40):
        d = gtsam.Pose2.Logmap(ref.atPose2(frame_key(k)).between(ours.atPose2(frame_key(k))))
        assert np.abs(d).max() < 1e-6
    assert v.atPose2(frame_key(5)).x() != pytest.approx(ours.atPose2(frame_key(5)).x())   # input left as it was


def test_batch_optimize_stops_where_no_step_lowers_the_error():
    g, v = _python_factor_problem(10)
    once = batch_optimize(g, v)
    again = batch_optimize(g, once, max_iterations=5)
    assert g.error(again) == pytest.approx(g.error(once), rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("mode", ["full", "fixed_lag"])
def test_backend_hands_python_factors_its_own_values_not_copies(mode):
    b = Backend(_conf(mode=mode))
    seen = []

    def err(this, values, H):
        seen.append(values)
        x = values.atPose2(this.keys()[0])
        if H is not None:
            H[0] = np.eye(3)
        return np.array([x.x() - 1.0, x.y(), x.theta()])

    for k in range(3):
        g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        v.insert(frame_key(k), gtsam.Pose2())
        g.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(3), [frame_key(k)], err))
        b.update(g, v, {k: float(k)})
    assert seen and all(s is b.solver.getLinearizationPoint() for s in seen)
    assert b.estimate(2).x() == pytest.approx(1.0)


def test_link_consistent_separates_a_jump():
    delta, Q = gtsam.Pose2(1.0, 0.0, 0.0), np.eye(3) * 1e-4
    thr = chi2.ppf(0.9999, 3)
    for jump, ok in [(0.0, True), (5.0, False)]:
        g = gtsam.NonlinearFactorGraph()
        g.add(F.prior_factor(0, gtsam.Pose2(), np.eye(3) * 1e-4))
        g.add(F.prior_factor(1, gtsam.Pose2(1.0 + jump, 0.0, 0.0), np.eye(3) * 1e-4))
        v = gtsam.Values()
        v.insert(frame_key(0), gtsam.Pose2())
        v.insert(frame_key(1), gtsam.Pose2(1.0 + jump, 0.0, 0.0))
        assert link_consistent(marginals(g, v), v, 1, delta, Q, thr) == ok


def test_initializer_with_the_map_offset_state_widens_the_start_up_covariance():
    conf = _conf(map_offset={"enabled": True, "prior_sigma_m": 1.0})
    dr = dead_reckoning(_straight(5), 0, 5)
    cov = np.diag([0.25, 0.25, 0.01])
    vis = [Measurement("visual", k, float(k), gtsam.Pose2(10.0 + 2.0 * k, 0.0, 0.0), cov) for k in (1, 3)]
    plain = Initializer(conf["startup"], Gate(conf, False, False), MapAreas(_conf()["map_offset"])).find(vis, dr, 0)
    wide = Initializer(conf["startup"], Gate(conf, True, False), MapAreas(conf["map_offset"])).find(vis, dr, 0)
    assert np.allclose(wide[1][:2, :2] - plain[1][:2, :2], np.eye(2))   # + the offset prior's 1 m²


def test_chi2_quantiles_match_scipy():
    from fusion.stats import chi2_cdf, chi2_ppf

    for dof in range(1, 13):
        for p in (0.01, 0.5, 0.9, 0.999, 0.9999, 0.99999):
            assert chi2_ppf(p, dof) == pytest.approx(chi2.ppf(p, dof), rel=1e-13)
        assert chi2_cdf(chi2.ppf(0.7, dof), dof) == pytest.approx(0.7, rel=1e-12)
    with pytest.raises(ValueError):
        chi2_ppf(1.0, 3)


# odometry buffer -----------------------------------------------------------------------------------
def test_odometry_buffer_integrates_twist_and_rejects_late_readings():
    buf = OdometryBuffer(default_conf["odometry"], error_states=True)
    for i in range(11):                                   # 2 m/s straight ahead, 10 Hz
        assert buf.add_twist(0.1 * i, 2.0, 0.0, 1e-4, 1e-6, newest_frame=None)
    assert not buf.add_twist(0.5, 2.0, 0.0, 1e-4, 1e-6, newest_frame=None)    # older than the newest reading
    assert not buf.add_twist(1.05, 2.0, 0.0, 1e-4, 1e-6, newest_frame=1.1)    # older than the newest frame
    delta, cov, J = buf.motion(0.0, 1.0)
    assert delta.x() == pytest.approx(2.0) and abs(delta.y()) < 1e-12 and abs(delta.theta()) < 1e-12
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    # the state is the reading's error (true = reading - error): d x / d scale = -distance
    assert J is not None and J.shape == (3, 2) and J[0, 0] == pytest.approx(-2.0, rel=1e-6)
    assert buf.held_speed(0.55) == pytest.approx(2.0)
    buf.prune(0.75)                                       # the reading held at 0.75 s stays
    assert buf.twist[0].stamp == pytest.approx(0.7)


def test_odometry_buffer_pose_form_has_no_error_state_jacobian():
    buf = OdometryBuffer(default_conf["odometry"], error_states=True)
    assert buf.add_pose(0.0, np.array([5.0, 5.0, 0.0]), None, None)
    assert buf.add_pose(1.0, np.array([5.0, 8.0, 0.0]), None, None)
    assert not buf.add_pose(1.0, np.array([5.0, 8.0, 0.0]), None, None)   # stamps must increase
    _, _, J = buf.motion(0.0, 1.0)
    assert J is None and buf.held_speed(1.0) == pytest.approx(3.0)


# error states ----------------------------------------------------------------------------------------
def test_error_states_keys_priors_and_steps_follow_the_config():
    st = ErrorStates(_conf(states={"gps_receivers": ["a", "b"]}, map_offset={"enabled": True, "area_m": 100.0}))
    assert st.keys(3) == [F.odom_state_key(3), F.gps_bias_key(3, 0), F.gps_bias_key(3, 1), F.map_offset_key(3)]
    assert st.receiver_index("b") == 1
    with pytest.raises(ValueError, match="unknown GPS receiver"):
        st.receiver_index("c")
    st.place(0, gtsam.Pose2(10.0, 10.0, 0.0))
    values = gtsam.Values()
    graph, kinds = st.priors(0, values)
    assert kinds == ["state_prior"] * 4 and values.size() == 4 and graph.size() == 4
    st.place(1, gtsam.Pose2(20.0, 10.0, 0.0))          # same 100-m area: the offset walks
    _, kinds = st.steps(1, 0.1)
    assert kinds.count("state") == 1 + 2 + 1 and "state_prior" not in kinds   # C walk, 2 exact GM steps, M walk
    builtin = ErrorStates(_conf(states={"gps_receivers": ["a", "b"], "gps_bias_step": "builtin"}))
    builtin.place(0, gtsam.Pose2(10.0, 10.0, 0.0))
    assert builtin.steps(1, 0.1)[1].count("state") == 1 + 2 * 2      # a walk and a pull per receiver
    st.place(2, gtsam.Pose2(150.0, 10.0, 0.0))         # another area: a fresh prior on M
    _, kinds = st.steps(2, 0.1)
    assert kinds[-1] == "state_prior" and st.leaves_area(1)
    plain = ErrorStates(_conf(states={"odometry": False, "gps_bias": False}))
    assert plain.keys(5) == [] and plain.receiver_index("anything") == 0 and plain.steps(1, 0.1)[1] == []
