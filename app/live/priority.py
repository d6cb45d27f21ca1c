"""Scheduling priority: web traffic must never delay a control loop on the cores it shares with them.

Two sides of one rule, in one place:

* a runner process asks for :data:`RUNNER_NICENESS` at its start, before its threads exist
  (:func:`raise_for_control_loop`; Linux keeps a niceness per thread, inherited by the threads a thread
  starts), where the system allows it (root, CAP_SYS_NICE or RLIMIT_NICE; otherwise it keeps the default
  and logs it);
* an API process lowers its own priority by ``REHAB_API_NICE`` (:func:`lower_priority`), once its runner
  forkserver exists: the runners are forked from that one and take its priority, not the API's.

Against anything else at the default priority a runner at -5 weighs about three times as much in the
scheduler; an API thread at +5 about a third (CFS weights, 1.25 per nice step). See ``docs/service.md``.
"""

from __future__ import annotations

import logging
import os

log = logging.getLogger("rehab.priority")

#: A runner process asks for this scheduling niceness (below the API's: a control loop goes before web traffic).
RUNNER_NICENESS = -5

#: This process's nice value before :func:`lower_priority` changed it (``None``: untouched).
_ORIGINAL_NICE: int | None = None


def raise_for_control_loop() -> None:
    """Ask for :data:`RUNNER_NICENESS` (call it before any other thread of the process exists: the loop, its
    writer and its monitor then all get it)."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, RUNNER_NICENESS)
    except OSError as exc:
        log.info("runner keeps the default scheduling priority (%s): web traffic shares the cores with it", exc)


def lower_priority(by: int) -> int:
    """Lower this process's scheduling priority (raise its nice value) by ``by``, thread by thread (on
    Linux the nice value belongs to each thread; threads started later inherit their creator's). Every
    thread ends at the process's original nice value plus ``by`` (calling it again changes nothing).
    Returns that value."""
    global _ORIGINAL_NICE
    if _ORIGINAL_NICE is None:
        _ORIGINAL_NICE = os.getpriority(os.PRIO_PROCESS, os.getpid())
    target = min(19, _ORIGINAL_NICE + by)
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [os.getpid()]
    for tid in tids:
        try:
            if os.getpriority(os.PRIO_PROCESS, tid) < target:
                os.setpriority(os.PRIO_PROCESS, tid, target)
        except OSError:
            log.warning("could not lower the priority of thread %s", tid)
    return target
