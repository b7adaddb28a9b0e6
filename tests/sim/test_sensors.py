"""GPS and odometry errors have the statistics the config asks for; trajectories are drivable."""

import numpy as np

from pureacl.sim.defaults import DEFAULT_CONF
from pureacl.sim.motion import gauss_markov, gps_errors, odometry, route_polyline, speed_profile


def test_gps_error_statistics():
    conf = dict(DEFAULT_CONF["gps"])
    conf.update(jump_rate_hz=0.02)
    rng = np.random.default_rng(0)
    t = np.arange(0, 4000, 0.1)
    e = gps_errors(rng, t, conf)
    assert abs(e["white"].std() - conf["white_sigma_m"]) < 0.03 * conf["white_sigma_m"]
    assert abs(e["bias"].std() - conf["bias_sigma_m"]) < 0.25 * conf["bias_sigma_m"]
    assert abs(e["alt"].std() - conf["alt_sigma_m"]) < 0.05 * conf["alt_sigma_m"]
    # jumps: Poisson events (rate) lasting jump_duration_s
    on = np.abs(e["jump"]).sum(1) > 0
    starts = np.count_nonzero(on[1:] & ~on[:-1])
    expected = conf["jump_rate_hz"] * 4000
    assert 0.5 * expected < starts < 1.5 * expected
    mean_dur = np.mean(conf["jump_duration_s"])
    assert 0.5 < on.mean() / (conf["jump_rate_hz"] * mean_dur) < 1.5
    assert np.allclose(e["total"], e["white"] + e["bias"] + e["jump"])


def test_gauss_markov_correlation_time():
    rng = np.random.default_rng(1)
    dt, tau, sigma = 1.0, 30.0, 2.0
    x = np.concatenate([gauss_markov(rng, 3000, dt, sigma, tau, 1)[:, 0] for _ in range(20)])
    lag = int(tau / dt)
    rho = np.corrcoef(x[:-lag], x[lag:])[0, 1]
    assert abs(rho - np.exp(-1)) < 0.1
    assert abs(x.std() - sigma) < 0.15 * sigma


def test_odometry_scale_and_bias_drift(small_town):
    conf = DEFAULT_CONF["odom"]
    rng = np.random.default_rng(2)
    path = route_polyline(rng, small_town.town.roads, 400.0, 0.5)
    traj = speed_profile(rng, path, DEFAULT_CONF["drive"], conf["rate_hz"], 30.0)
    scales, biases = [], []
    for _ in range(300):
        o = odometry(rng, traj, conf)
        scales.append(o["scale"])
        biases.append(o["bias"])
        resid_v = o["v"] - traj.v * (1 + o["scale"])
        resid_w = o["yaw_rate"] - traj.yaw_rate - o["bias"]
    assert abs(resid_v.std() - conf["v_sigma"]) < 0.1 * conf["v_sigma"]
    assert abs(resid_w.std() - conf["yaw_rate_sigma"]) < 0.1 * conf["yaw_rate_sigma"]
    assert abs(np.std(scales) - conf["scale_sigma"]) < 0.2 * conf["scale_sigma"]
    assert abs(np.std(biases) - conf["yaw_rate_bias_sigma"]) < 0.2 * conf["yaw_rate_bias_sigma"]
    # integrated odometry drifts: distance error ~ scale error
    dist_true = np.sum(traj.v) / conf["rate_hz"]
    dist_odo = np.sum(o["v"]) / conf["rate_hz"]
    assert abs(dist_odo / dist_true - 1 - o["scale"]) < 0.01


def test_trajectory_speed_and_turn_limits(small_town):
    conf = DEFAULT_CONF["drive"]
    rng = np.random.default_rng(3)
    path = route_polyline(rng, small_town.town.roads, 600.0, 0.5)
    traj = speed_profile(rng, path, conf, 50.0, 40.0)
    assert traj.v.max() <= conf["speed_max"] + 1e-6
    assert traj.v.min() >= 0.5 * conf["speed_min"]
    assert np.abs(traj.v * traj.yaw_rate).max() < 2.0 * conf["a_lat_max"]
    step = np.hypot(np.diff(traj.x), np.diff(traj.y)) * 50.0
    assert np.allclose(step[5:-5], traj.v[:-1][5:-5], atol=0.3)
    # heading follows the direction of motion
    hd = np.arctan2(np.diff(traj.y), np.diff(traj.x))
    dyaw = (hd - traj.yaw[:-1] + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(dyaw[5:-5]).max() < 0.1
