"""jaxho.interrupt's pieces, in this process: a signal inside a commit waits for its end, and becomes one exception."""

import os
import signal
import time

import pytest

from jaxho import interrupt


def test_a_signal_during_a_deferred_block_is_raised_when_the_block_is_done():
    steps = []
    with pytest.raises(interrupt.Interrupted) as e:
        with interrupt.signals_raise():
            with interrupt.deferred():
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(0.05)
                steps.append("the commit finished")
            steps.append("not reached")
    assert steps == ["the commit finished"] and e.value.exit_status == 143 and e.value.name == "SIGTERM"
    assert signal.getsignal(signal.SIGTERM) is not interrupt._handler  # the handlers are put back


def test_outside_the_command_line_ctrl_c_in_a_commit_is_a_keyboardinterrupt_after_it():
    """generate() called from Python or a notebook: the default handler's KeyboardInterrupt, once the block is whole.
    (Python's own handler installed first: a process started in the background, ``cmd &``, inherits SIGINT
    ignored, and an ignored Ctrl-C stays ignored inside the block too.)"""
    steps = []
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            with interrupt.deferred():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)
                steps.append("the commit finished")
        assert steps == ["the commit finished"]
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, before)


def test_ctrl_c_is_130_and_sigterm_143():
    assert interrupt.Interrupted(signal.SIGINT).exit_status == 130
    assert interrupt.Interrupted(signal.SIGINT).name == "Ctrl-C (SIGINT)"
    assert interrupt.Interrupted(signal.SIGTERM).exit_status == 143
