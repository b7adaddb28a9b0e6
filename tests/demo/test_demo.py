"""`pureacl demo` at the tiny size: town -> zenoh service -> replay -> table -> HTML report, cleanly stopped."""

from __future__ import annotations

import base64
import json
import math
import os
import re
import threading
from pathlib import Path

import pytest

from pureacl.app import cli
from pureacl.app.demo import METHODS, build_conf, check_unseen, sim_conf_of
from pureacl.config import ConfigError


def _children() -> list[int]:
    """Pids of live processes whose parent is this process."""
    me, out = os.getpid(), []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == me and fields[0] != "Z":
            out.append(int(d.name))
    return out


@pytest.mark.slow
def test_tiny_demo_end_to_end(tmp_path, capsys, shipped_front):
    before = set(_children())
    out = tmp_path / "out"
    # lockstep: every frame is handled on a machine of any speed (real time drops frames on a loaded one)
    rc = cli.main(["demo", "--tiny", "--out", str(out), "--checkpoint", str(shipped_front), "--no-progress",
                   f"data.root={tmp_path / 'towns'}", "replay.lockstep=true"])
    printed = capsys.readouterr().out
    assert rc == 0, printed
    res = json.loads((out / "results.json").read_text())
    # the table: one row per method, each with poses and finite figures, printed too
    assert [r["method"] for r in res["rows"]] == list(METHODS)
    for r in res["rows"]:
        assert r["poses"] > 0, r
        assert all(math.isfinite(r[k]) and r[k] >= 0 for k in ("ate_m", "lateral_m", "longitudinal_m", "yaw_deg")), r
        assert r["method"] in printed
    assert res["rows"][0]["ate_m"] < 20  # GPS only: the simulator's few-metre noise, matched to the right stamps
    # the visual fixes help, not hurt: smoothed well below GPS alone (a 128-px patch once made them run away)
    ate = {r["method"]: r["ate_m"] for r in res["rows"]}
    assert ate["smoothed offline"] < 0.5 * ate["GPS only"], ate
    # the service really ran over zenoh: frames published, processed, fused poses received
    assert res["published"] == res["processed"] == res["fused"] == 41 and res["dropped"] == 0
    assert res["visual"] > 0
    # one self-contained report with the four figures embedded
    report = Path(res["report"])
    assert report.exists() and str(report) in printed
    page = report.read_text()
    images = re.findall(r"src='data:image/png;base64,([A-Za-z0-9+/=]+)'", page)
    assert len(images) == 4
    assert all(base64.b64decode(im)[:8] == b"\x89PNG\r\n\x1a\n" for im in images)
    for heading in ("satellite map", "Error over time", "confidence maps", "latency"):
        assert heading in page
    # stopped cleanly: no child process, no service or replay thread left
    assert set(_children()) <= before
    assert not [t.name for t in threading.enumerate() if t.name.startswith("pureacl-") and t.is_alive()]
    # a second run reuses the cached town
    rc = cli.main(["demo", "--tiny", "--out", str(out), "--checkpoint", str(shipped_front), "--no-progress",
                   "--no-report", f"data.root={tmp_path / 'towns'}"])
    assert rc == 0 and "reused town" in capsys.readouterr().out
    assert len(list((tmp_path / "towns").iterdir())) == 1


def test_demo_conf_is_strict_and_flags_apply():
    conf = build_conf(tiny=True, frames=12, rate=3.0, report=False, overrides=["service.every_n=2"])
    assert conf["sim"]["frames"] == 12 and conf["replay"]["rate"] == 3.0 and not conf["report"]["enabled"]
    assert conf["service"]["every_n"] == 2
    sim = sim_conf_of(conf)
    assert sim["splits"]["frames_per_drive"] == 12 and sim["size"] == "160x48"
    assert sim["gps"]["rate_hz"] == sim["drive"]["rate_hz"] == 5.0  # GPS fixes on the camera stamps
    with pytest.raises(ConfigError):
        build_conf(overrides=["sim.sed=3"])
    with pytest.raises(ConfigError):
        sim_conf_of(build_conf(overrides=["sim.overrides={gsp: {rate_hz: 1}}"]))


def test_demo_refuses_a_training_town(tmp_path):
    ckpt = tmp_path / "missing.pt"   # no training record: the shipped dataset configs still count
    check_unseen(sim_conf_of(build_conf()), ckpt, tmp_path)           # the default demo town is unseen
    with pytest.raises(RuntimeError, match="seed"):
        check_unseen(sim_conf_of(build_conf(overrides=["sim.seed=0"])), ckpt, tmp_path)   # sim_default's towns
    with pytest.raises(RuntimeError, match="from a town"):
        check_unseen(sim_conf_of(build_conf(overrides=["sim.origin.lat=49.011", "sim.origin.lon=8.416"])),
                     ckpt, tmp_path)


def test_demo_passes_fusion_overrides_through_and_rejects_misspellings():
    from pureacl.app.demo import build_conf
    from pureacl.errors import ConfigError

    c = build_conf("demo", overrides=["service.fusion.visual.inlier.min_prob=0.5"])
    f = c["service"]["fusion"]
    assert f["mode"] == "full" and f["visual"] == {"inlier": {"min_prob": 0.5}}
    assert f["map_offset"] == {"enabled": True, "prior_sigma_m": 0.3}     # the shipped demo.yaml's
    with pytest.raises(ConfigError, match="service.threadz"):
        build_conf("demo", overrides=["service.threadz=1"])


def test_demo_passes_its_startup_prior_to_the_service(tmp_path):
    from pureacl.app.demo import service_conf

    (tmp_path / "meta.json").write_text("{}")
    conf = build_conf("demo")
    assert conf["service"]["startup_prior"] == [5.0, 0.26]      # the model's trained range: 5 m, 15 deg
    sc = service_conf(conf, tmp_path, tmp_path / "m.pt", "tcp/127.0.0.1:7447", tmp_path / "j.sqlite")
    assert sc["localizer"]["startup_prior"] == {"max_sigma_xy": 5.0, "max_sigma_yaw": 0.26}
    conf["service"]["startup_prior"] = None
    sc = service_conf(conf, tmp_path, tmp_path / "m.pt", "tcp/127.0.0.1:7447", tmp_path / "j.sqlite")
    assert sc["localizer"]["startup_prior"] is None


def test_demo_engine_takes_the_drives_sensor_error_models(tmp_path):
    """The demo's fusion gets the drive's GPS receiver (bias, multipath) and odometry models from meta.json, as
    `pureacl drift` does; the demo's own fusion keys win; service.sensor_spec=false leaves them out."""
    import json

    from pureacl.app.demo import service_conf

    gps = {"bias_sigma_m": 2.5, "bias_tau_s": 40.0, "jump_rate_hz": 0.01, "jump_sigma_m": 6.0,
           "jump_duration_s": [2.0, 6.0]}
    (tmp_path / "meta.json").write_text(json.dumps({"noise": {"gps": gps, "odom": {"scale_sigma": 0.02}}}))
    conf = build_conf("demo", overrides=["service.fusion.states.gps_bias_tau_s=30.0"])
    f = service_conf(conf, tmp_path, tmp_path / "m.pt", "tcp/127.0.0.1:7447", tmp_path / "j.sqlite")["fusion"]
    st = f["states"]
    assert st["gps_bias_sigma"] == 2.5 and st["gps_bias_tau_s"] == 30.0            # the demo's key wins
    assert st["gps_multipath_sigma"] == pytest.approx(1.2) and f["odometry"]["rel_sigma_v"] == 0.02
    assert f["map_offset"]["enabled"] and f["mode"] == "full"
    conf["service"]["sensor_spec"] = False
    f = service_conf(conf, tmp_path, tmp_path / "m.pt", "tcp/127.0.0.1:7447", tmp_path / "j.sqlite")["fusion"]
    assert f["states"]["gps_multipath_sigma"] == 0.0 and f["states"]["gps_bias_tau_s"] == 30.0
