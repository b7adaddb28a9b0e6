"""The container health check against a live service and against none."""

from __future__ import annotations

from service.healthcheck import check, main


def test_healthcheck_ok_with_service_and_fails_without(endpoint, drive1, make_conf, running):
    ok, msg = check([endpoint], "pureacl/v1", "svc-0", timeout=1.0)
    assert not ok and "no reply" in msg
    running(make_conf(endpoint, drive1))
    ok, msg = check([endpoint], "pureacl/v1", "svc-0", timeout=5.0)
    assert ok and "car1" in msg
    assert main(["--connect", endpoint, "--instance", "svc-0"]) == 0
    assert main(["--connect", endpoint, "--instance", "other", "--timeout", "1"]) == 1
