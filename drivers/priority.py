"""OS scheduling priority of the app's own processes, portably (no Qt).

Two processes beside the app's are not at its priority:

* the **decoder process** (:mod:`decoder.inference_process`) asks for a *higher* one, so that a
  window's inference is not left waiting for a core behind the app's other work (the scope, the
  camera, the recorder) and the simulated or real headset software. Windows gives any user
  ``ABOVE_NORMAL_PRIORITY_CLASS``; on Linux and macOS a negative nice needs the right to it
  (root, ``CAP_SYS_NICE``, or an ``RLIMIT_NICE`` from ``/etc/security/limits.conf``). Refused, it
  stays at the app's priority and says so once in the log; nothing else changes.
* the **training process** (:mod:`app.training.process`) runs *lower* (nice 10, Windows
  ``BELOW_NORMAL_PRIORITY_CLASS``), so cues and acquisition come first.

A process's priority covers all its threads (torch's pool too). Both functions only ever move
a process's priority in the asked direction, and never raise.
"""

from __future__ import annotations

import logging
import os
import sys

log = logging.getLogger(__name__)

#: the decoder process's POSIX nice where it may raise itself (Windows: ABOVE_NORMAL)
DECODER_NICE = -5
#: the training process's POSIX nice (Windows: BELOW_NORMAL)
TRAINING_NICE = 10

_BELOW_NORMAL_PRIORITY_CLASS = 0x00004000
_ABOVE_NORMAL_PRIORITY_CLASS = 0x00008000


def _set_windows_class(priority_class: int) -> bool:
    import ctypes

    kernel32 = ctypes.windll.kernel32
    return bool(kernel32.SetPriorityClass(kernel32.GetCurrentProcess(), priority_class))


def lower_process_priority(nice: int = TRAINING_NICE) -> bool:
    """Lower this process's priority: POSIX ``nice`` (never raised back if it is already lower),
    on Windows ``BELOW_NORMAL_PRIORITY_CLASS``. Returns whether it is now that low."""
    try:
        if sys.platform == "win32":
            return _set_windows_class(_BELOW_NORMAL_PRIORITY_CLASS)
        if os.getpriority(os.PRIO_PROCESS, 0) < nice:
            os.setpriority(os.PRIO_PROCESS, 0, nice)
        return True
    except (OSError, AttributeError):
        log.debug("could not lower this process's priority", exc_info=True)
    return False


def raise_process_priority(nice: int = DECODER_NICE) -> bool:
    """Raise this process's priority where the OS allows it: POSIX ``nice`` (never lowered if it
    is already higher), on Windows ``ABOVE_NORMAL_PRIORITY_CLASS``. Returns whether it is now that
    high; a refusal (no right to a negative nice) is logged once and returns False."""
    try:
        if sys.platform == "win32":
            return _set_windows_class(_ABOVE_NORMAL_PRIORITY_CLASS)
        if os.getpriority(os.PRIO_PROCESS, 0) > nice:
            os.setpriority(os.PRIO_PROCESS, 0, nice)
        return True
    except PermissionError:
        log.info(
            "the decoder process stays at normal priority: this user may not raise it (nice %d needs "
            "CAP_SYS_NICE or an RLIMIT_NICE entry in /etc/security/limits.conf)",
            nice,
        )
    except (OSError, AttributeError):
        log.debug("could not raise this process's priority", exc_info=True)
    return False
