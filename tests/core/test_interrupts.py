"""mirefine.core.interrupts: a Ctrl-C swallowed by native code still stops the work at the next
check, and the previous handler comes back."""
import os
import signal
import time

import pytest

from mirefine.core.interrupts import catch_interrupts, check_interrupt


def test_a_swallowed_interrupt_is_raised_again_at_the_next_check():
    before = signal.getsignal(signal.SIGINT)
    with catch_interrupts():
        check_interrupt()                       # nothing requested: no-op
        try:                                    # what a native extension that drops the exception does
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.5)
        except KeyboardInterrupt:
            pass
        with pytest.raises(KeyboardInterrupt):
            check_interrupt()
    assert signal.getsignal(signal.SIGINT) is before
    check_interrupt()                           # cleared on exit
