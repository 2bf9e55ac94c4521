"""The GPU contact-overflow watch (o3f_maniskill/physx_watch.py) against lines written to the real
file descriptor 2, as PhysX's C++ logger writes them."""

import os
import time

import pytest

from o3f_maniskill.physx_watch import ContactBufferOverflow, PhysxOverflowWatch


def _settle(watch, want: int, timeout: float = 5.0) -> None:
    end = time.time() + timeout
    while len(watch.messages) < want and time.time() < end:
        time.sleep(0.01)


def test_overflow_lines_raise_and_everything_is_forwarded(capfd):
    watch = PhysxOverflowWatch().start()
    try:
        os.write(2, b"[warning] an ordinary line, numpy overflow encountered in exp\n")
        time.sleep(0.2)
        watch.check()  # nothing PhysX-specific yet
        os.write(2, b"PxgNarrowphaseCore: Contact buffer overflow detected, please increase its size to at "
                    b"least 2100000 in the scene desc!\n")
        _settle(watch, 1)
        with pytest.raises(ContactBufferOverflow, match="max_rigid_contact_count") as err:
            watch.check()
        assert "2100000" in str(err.value)
        watch.check()  # reported once
        os.write(2, b"The application needs to increase PxgDynamicsMemoryConfig::foundLostPairsCapacity to 5000")
    finally:
        watch.stop()  # the unterminated last line is read at the end too
    with pytest.raises(ContactBufferOverflow, match="foundLostPairsCapacity"):
        watch.check()
    err = capfd.readouterr().err
    assert "an ordinary line" in err and "Contact buffer overflow detected" in err  # nothing swallowed
    os.write(2, b"after stop\n")
    assert "after stop" in capfd.readouterr().err and not watch.messages  # stderr is back, unwatched
