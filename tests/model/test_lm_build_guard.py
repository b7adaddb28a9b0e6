"""The build guard of the LM C++ kernels: a killed build's baton no longer hangs every later load."""

import fcntl
import threading

from pureacl.model import lm_fast


def test_a_stale_baton_is_removed(tmp_path):
    baton = tmp_path / "lock"
    baton.write_text("")  # what torch's FileBaton leaves when its build was killed
    with lm_fast.build_guard(tmp_path):
        assert not baton.exists()
    assert (tmp_path / ".pureacl_build.lock").exists()


def test_a_live_build_is_waited_for_not_broken(tmp_path):
    baton = tmp_path / "lock"
    baton.write_text("")
    entered = threading.Event()

    def second_loader():
        with lm_fast.build_guard(tmp_path):
            entered.set()

    with open(tmp_path / ".pureacl_build.lock", "a+") as fh:  # a build of ours in progress
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        t = threading.Thread(target=second_loader, daemon=True)
        t.start()
        assert not entered.wait(0.3)
        assert baton.exists()  # the running build's baton is left alone
        baton.unlink()  # that build finishes and drops its baton
        fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
    assert entered.wait(10.0)
    t.join(10.0)
