"""The safety controller's concurrency protocol, as a model for :mod:`._search`.

One robot, its safety controller and up to three concurrent requests. The model
keeps exactly what decides safety under concurrency and nothing else:

* the robot's safety state, decided by the generated machine (``step``), so the
  model executes the same table as the runtime;
* the controller's per-robot write lock (a plain, non-reentrant lock with an owner
  thread), the ``leaving`` flag of a transition out of armed, the transient state
  committed BEFORE the callbacks run (lock released meanwhile, the driver thread
  noted), run ids so that only a run's own outcome leaves its disarming period, and
  the ``run_done`` event a shutdown waits on;
* the routing of a request through a flagged command (``safety/_routing.py``: the
  pre-check, joining a stop, the flip through ``ctx.safety``, mapping the command's
  result), the robot runtime's command admission (one atomic step under the robot's
  lock, ``robot/_robot.py``), the flagged arm/disarm commands running on their own
  thread, cancellation of running commands, and ``robot.stop()``: the robot's
  stopping flag, the shutdown disarm, forgetting the robot, cancelling and joining
  command threads;
* a SIGTERM/SIGINT shutdown that runs ON the thread of another request
  (Python runs signal handlers on the main thread between bytecodes), so it sees
  that thread as the lock owner or disarm driver, and that thread cannot move until
  the handler returns;
* the disarm callbacks as one atomic run whose outcome is the hardware's: every run
  succeeds, or every run fails (both are explored).

Two protocols share the code and differ where ``new`` is tested: ``OLD`` is the
controller and robot runtime as they were before the protocol fixes (the model
must find three races there), ``NEW`` adds N1-N4 of docs/concurrency.md. The new
protocol has two routed disarms, told apart by ``fast``: N5, the fast path of a
handler that flips first (the built-in ``Disarm``: admission, then the flip on the
CALLER's thread, then the command thread for what is left), and the command-thread
order of a handler that works before its flip (``fast=False``).

Not modelled (covered by the runtime's tests instead): timeouts (every wait is
unbounded, so a wait that could hang is reported as a deadlock), pre-arm checks and
arm gates, more than one robot, callbacks that fail only sometimes, a command
handler that fails by itself, the guardian process (it acts after the robot process
is gone, when there is nothing left to interleave with; its state mirror is
written under the write lock, so it sees commits in order). Who runs a disarm that
missed the guardian's deadline, the guardian or the robot, is the separate model of
:mod:`._claim`.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Iterator, Sequence
from typing import NamedTuple

from beambots._generated import Event, RejectCode, SafetyState, step
from beambots.guardian._decide import Machine

# The guardian's own decision functions over the generated machine.
LOST = Machine()

DISARMED, ARMED, DISARMING, ERROR = "disarmed", "armed", "disarming", "error"

# Every request kind the model can run concurrently.
KINDS = ("arm", "routed_arm", "disarm", "routed_disarm", "stop", "topology_down",
         "shutdown", "force_disarm")
# The robot process dies and the guardian (another process) makes the robot safe.
GUARDIAN = "process_lost"

# Every (from, to) the table allows: a commit outside this set is the runtime
# deciding by itself.
EDGES = frozenset((s.value, st.target.value) for s in SafetyState for e in Event
                  if (st := step(s, e)).target is not None)

# Codes a caller may be given (the spec declares every one, in and outside the
# cells); "ok" is a request that succeeded.
TABLE_CODES = frozenset(c.value for c in RejectCode) | {"ok"}

# Rejections of a flip that mean another request already does what was asked.
SUPERSEDED = frozenset({"already_armed", "already_disarmed", "already_disarming", "already_in_error"})

# Safeguards of both protocols that a test may remove (``Protocol(without=...)``) to
# show that the invariant each one protects can fail in this model.
SAFEGUARDS = {
    "leaving_check": "no_command_admitted_while_disarming",
    "signal_reentry_check": "no_deadlock",
    "code_translation": "every_request_gets_a_code_from_the_table",
    "outcome_from_report": "a_failed_run_never_ends_in_disarmed",
    "guardian_acts": "a_lost_robot_ends_safe_or_in_fault",
    "inline_when_stopping": "every_command_thread_is_joined",
    "pending_step": "a_failed_run_never_ends_in_disarmed",
}

INVARIANTS = (
    "nothing_arms_once_a_stop_has_begun",
    "never_forgotten_while_armed",
    "a_failed_run_never_ends_in_disarmed",
    "no_command_admitted_while_disarming",
    "every_request_gets_a_code_from_the_table",
    "routing_failures_are_real",
    "no_error_without_a_fault",
    "no_deadlock",
    "commits_follow_the_table",
    "a_lost_robot_ends_safe_or_in_fault",
    "every_command_thread_is_joined",
)


class Shared(NamedTuple):
    """Everything the threads share (plus ghost fields that only the checks read)."""

    state: str
    lock: int | None = None          # thread owning the controller's write lock
    leaving: bool = False            # a transition out of armed is under way
    run_id: int = 0
    run_done: bool = True            # no transient disarm run in flight
    driver: int | None = None        # thread waiting on a transient run's callbacks
    registered: bool = True          # the controller still knows the robot
    robot_stopping: bool = False     # robot.stop() began (the robot's own flag)
    ctl_stopping: bool = False       # N1: the controller marked the robot stopping
    stop_done: bool = False          # N3: the stop's own disarm is over
    stop_report: str | None = None   # N3: what that disarm reported
    running: frozenset[int] = frozenset()   # requests whose command thread runs
    arm_cmds: frozenset[int] = frozenset()  # ... of which arm commands
    cancelled: frozenset[int] = frozenset()
    joins: frozenset[int] | None = None     # the command threads the stop listed to join (None: not yet)
    hw_ok: bool = True               # every callback run succeeds (else every one fails)
    last_report: str | None = None
    # ghosts
    stop_begun: bool = False
    armed_after_stop: bool = False
    disarmed_in_doubt: bool = False  # disarmed was committed while a failure was unacknowledged
    doubt: bool = False              # a run failed and no operator acknowledged since
    acks: int = 0                    # acknowledgements so far (a run started before one is old news)
    faulted: bool = False            # a run failed, a topology went down, or started in error
    admitted_while_disarming: bool = False
    dead: bool = False               # the robot process is gone: its threads move no more
    pending: tuple[str, str, str] | None = None  # new: the guardian was told a step before its callbacks
    off_table: bool = False          # a commit the table has no edge for
    orphan: bool = False             # a command thread started after the stop listed those it joins


class Proc(NamedTuple):
    """One request: its program counter and locals."""

    pid: int
    kind: str
    pc: str = "start"
    thread: str = "main"             # "main": the caller's thread; "cmd": its command's thread
    code: str | None = None          # what the caller got, once done
    ran: bool = False                # its flagged command ran (and may truly have failed)
    flipped: bool = False
    exc: str | None = None
    host: int | None = None          # shutdown: the request whose thread the signal interrupted
    ret: str = ""                    # where _fire returns to
    fev: str = ""                    # the event _fire applies
    fres: str = ""                   # _fire's outcome: "accepted", "report:ok|failed", "reject:<code>"
    fsrc: str = ""
    ftarget: str = ""
    myrun: int = 0
    epoch: int = 0                   # acknowledgements seen when its run started

    @property
    def done(self) -> bool:
        return self.pc == "done"


Global = tuple[Shared, tuple[Proc, ...]]
Steps = list[tuple[str, Shared, Proc]]


def tid(p: Proc) -> int:
    """The thread a step of ``p`` runs on (a signal runs on its host's thread)."""
    if p.kind == "shutdown" and p.host is not None:
        return p.host
    return p.pid if p.thread == "main" else 100 + p.pid


class Protocol:
    """The controller's protocol, old or new, for one combination of requests."""

    def __init__(self, kinds: Sequence[str], *, new: bool, fast: bool | None = None,
                 starts: Iterable[str] = (DISARMED, ARMED, ERROR),
                 without: Iterable[str] = ()) -> None:
        unknown = [k for k in kinds if k not in KINDS and k != GUARDIAN]
        if unknown:
            raise ValueError(f"unknown request kind(s) {unknown}; expected some of {KINDS + (GUARDIAN,)}")
        if fast and not new:
            raise ValueError("the routed disarm's fast path (fast=True) is part of the new protocol only")
        self.kinds = tuple(kinds)
        self.new = new
        # N5: the routed disarm's handler flips first (the built-in Disarm), so the
        # flip is made on the caller's thread before the command thread starts.
        self.fast = new if fast is None else fast
        self.starts = tuple(starts)
        self.without = frozenset(without)
        bad = self.without - SAFEGUARDS.keys()
        if bad:
            raise ValueError(f"unknown safeguard(s) {sorted(bad)}; expected some of {sorted(SAFEGUARDS)}")

    # -- the System protocol of _search ------------------------------------
    def initial(self) -> Iterator[Global]:
        procs = tuple(Proc(i + 1, k) for i, k in enumerate(self.kinds))
        for state, hw_ok in itertools.product(self.starts, (True, False)):
            yield Shared(state=state, hw_ok=hw_ok, faulted=state == ERROR), procs

    def successors(self, g: Global) -> Iterator[tuple[str, Global]]:
        sh, procs = g
        for i, p in enumerate(procs):
            if p.done or self._interrupted(p, procs) or (sh.dead and p.kind != GUARDIAN):
                continue
            for label, sh2, p2 in self._step(sh, p, procs):
                yield f"p{p.pid} {p.kind}: {label}", (sh2, procs[:i] + (p2,) + procs[i + 1:])

    def violations(self, g: Global) -> Iterator[str]:
        sh, procs = g
        if sh.armed_after_stop:
            yield "nothing_arms_once_a_stop_has_begun"
        if not sh.registered and sh.state == ARMED:
            yield "never_forgotten_while_armed"
        if sh.disarmed_in_doubt:
            yield "a_failed_run_never_ends_in_disarmed"
        if sh.admitted_while_disarming:
            yield "no_command_admitted_while_disarming"
        for p in procs:
            if p.done and p.code not in TABLE_CODES:
                yield "every_request_gets_a_code_from_the_table"
            if p.done and p.code in ("arm_command_failed", "disarm_command_failed") and not p.ran:
                yield "routing_failures_are_real"
        if sh.state == ERROR and not sh.faulted:
            yield "no_error_without_a_fault"
        if sh.off_table:
            yield "commits_follow_the_table"
        if sh.orphan:
            yield "every_command_thread_is_joined"

    def final_violations(self, g: Global) -> Iterator[str]:
        sh, procs = g
        # The requests of a dead process never finish: that is not a deadlock.
        if not all(p.done or (sh.dead and p.kind != GUARDIAN) for p in procs):
            yield "no_deadlock"
        if sh.dead and sh.state not in (DISARMED, ERROR):
            yield "a_lost_robot_ends_safe_or_in_fault"
        if sh.state == DISARMED and sh.doubt:
            # Checked at the end only: mid-way, a thread interrupted by a signal may
            # still be about to commit error.
            yield "a_failed_run_never_ends_in_disarmed"

    # -- helpers ------------------------------------------------------------
    @staticmethod
    def _interrupted(p: Proc, procs: tuple[Proc, ...]) -> bool:
        """A signal handler runs on ``p``'s main thread: ``p`` waits until it returns."""
        return p.thread == "main" and any(
            q.kind == "shutdown" and q.host == p.pid and q.pc not in ("start", "done") for q in procs)

    @staticmethod
    def _commit(sh: Shared, target: str) -> Shared:
        return sh._replace(state=target, leaving=False,
                           off_table=sh.off_table or (target != sh.state and (sh.state, target) not in EDGES),
                           armed_after_stop=sh.armed_after_stop or (target == ARMED and sh.stop_begun),
                           disarmed_in_doubt=sh.disarmed_in_doubt or (target == DISARMED and sh.doubt))

    @staticmethod
    def _ran_callbacks(sh: Shared, epoch: int | None = None) -> tuple[Shared, str]:
        # A failure puts the hardware in doubt unless an operator acknowledged the
        # error after this run began (the acknowledgement covers what it reports).
        ok = sh.hw_ok
        fresh = epoch is None or epoch == sh.acks
        sh = sh._replace(last_report="ok" if ok else "failed",
                         doubt=sh.doubt or (not ok and fresh), faulted=sh.faulted or not ok)
        return sh, "ok" if ok else "failed"

    def _call_fire(self, p: Proc, event: str, ret: str) -> Proc:
        return p._replace(pc="F0", fev=event, ret=ret)

    # -- the controller's _fire: lock, decide, act, commit ------------------
    def _fire(self, sh: Shared, p: Proc) -> Steps:
        me = tid(p)
        if p.pc == "F0":
            if sh.lock is not None:
                return []  # blocked (on its own thread's lock too: threading.Lock is not reentrant)
            src, event = sh.state, p.fev
            st = step(src, event)
            if self.new and event == Event.ARM and sh.ctl_stopping:
                # N1: once a stop has begun no arm is admitted, at the flip included.
                return [(f"_fire({event}) under lock: refused, stopping", sh, p._replace(
                    pc=p.ret, fres="reject:stopping"))]
            if st.reject is not None:
                return [(f"_fire({event}) under lock: {src} refuses ({st.reject})", sh, p._replace(
                    pc=p.ret, fres=f"reject:{st.reject}"))]
            target = st.target.value
            sh = sh._replace(lock=me)
            if "cancel_commands" in st.actions:
                if src == ARMED and target != ARMED:
                    sh = sh._replace(leaving=True)
                sh = sh._replace(cancelled=sh.cancelled | sh.running)
            if "acknowledge" in st.actions:
                sh = sh._replace(doubt=False, acks=sh.acks + 1)
            if "run_callbacks" not in st.actions:
                if target != src:
                    sh = self._commit(sh, target)
                return [(f"_fire({event}) under lock: {src} -> {target}", sh._replace(lock=None, leaving=False),
                         p._replace(pc=p.ret, fres="accepted"))]
            if target != src and step(target, Event.CALLBACKS_OK).reject is None:
                # Transient target: commit it, then run the callbacks without the lock.
                sh = self._commit(sh, target)
                sh = sh._replace(run_id=sh.run_id + 1, run_done=False, lock=None, leaving=False, driver=me)
                return [(f"_fire({event}) under lock: {src} -> {target}, run {sh.run_id} starts, lock released",
                         sh, p._replace(pc="F_run", myrun=sh.run_id, ftarget=target, epoch=sh.acks))]
            if self.new and target != src and "pending_step" not in self.without:
                # The controller tells the guardian the step before these callbacks run.
                sh = sh._replace(pending=(src, target, str(event)))
            return [(f"_fire({event}) takes the lock: {src} -> {target} after the callbacks",
                     sh, p._replace(pc="F_locked", fsrc=src, ftarget=target))]
        if p.pc == "F_run":
            sh, outcome = self._ran_callbacks(sh, p.epoch)
            return [(f"run {p.myrun}: callbacks {outcome} (no lock held)", sh, p._replace(pc="F_fin", fres=outcome))]
        if p.pc == "F_fin":
            if sh.lock is not None:
                return []
            ok = p.fres == "ok" or "outcome_from_report" in self.without
            outcome = Event.CALLBACKS_OK if ok else Event.CALLBACKS_FAILED
            label = f"run {p.myrun} finishes"
            if sh.run_id == p.myrun and sh.state == p.ftarget:
                st = step(p.ftarget, outcome)
                if st.reject is None and st.target.value != p.ftarget:
                    sh = self._commit(sh, st.target.value)
                    label += f": {p.ftarget} -> {st.target.value}"
            else:
                label += f": state is {sh.state}, outcome dropped"
            return [(label, sh._replace(driver=None, run_done=True),
                     p._replace(pc=p.ret, fres=f"report:{p.fres}"))]
        if p.pc == "F_locked":
            sh, outcome = self._ran_callbacks(sh)
            return [(f"callbacks {outcome} under the lock", sh, p._replace(pc="F_commit", fres=outcome))]
        if p.pc == "F_commit":
            if p.ftarget != p.fsrc:
                sh = self._commit(sh, p.ftarget)
            return [(f"commits {p.fsrc} -> {p.ftarget}, lock released",
                     sh._replace(lock=None, leaving=False, pending=None),
                     p._replace(pc=p.ret, fres=f"report:{p.fres}"))]
        raise AssertionError(p.pc)

    # -- the requests -------------------------------------------------------
    def _step(self, sh: Shared, p: Proc, procs: tuple[Proc, ...]) -> Steps:
        if p.pc.startswith("F"):
            return self._fire(sh, p)
        return getattr(self, f"_{p.kind}")(sh, p, procs)

    @staticmethod
    def _done(label: str, sh: Shared, p: Proc, code: str) -> Steps:
        return [(f"{label} -> returns {code}", sh, p._replace(pc="done", code=code))]

    def _look_up(self, sh: Shared, p: Proc, label: str, then: Proc) -> Steps:
        """The controller's ``_rec``: ``not_registered`` once the robot is forgotten."""
        if not sh.registered:
            return self._done("look up the robot: not registered", sh, p, "not_registered")
        return [(label, sh, then)]

    def _direct(self, sh: Shared, p: Proc, event: Event) -> Steps:
        """A direct request (``flip_arm``, ``flip_disarm``, ``force_disarm``): look the
        robot up without a lock, then fire ``event``."""
        if p.pc == "start":
            return self._look_up(sh, p, "looks the robot up (no lock)", self._call_fire(p, event, "fired"))
        if p.pc != "fired":
            raise AssertionError(p.pc)
        if event == Event.DISARM:
            return self._done("disarm", sh, p, self._disarm_code(sh, p.fres))
        return self._done(event.value, sh, p, "ok" if p.fres == "accepted" else p.fres[7:])

    def _arm(self, sh: Shared, p: Proc, procs) -> Steps:
        return self._direct(sh, p, Event.ARM)

    def _force_disarm(self, sh: Shared, p: Proc, procs) -> Steps:
        return self._direct(sh, p, Event.FORCE_DISARM)

    def _disarm(self, sh: Shared, p: Proc, procs) -> Steps:
        return self._direct(sh, p, Event.DISARM)

    @staticmethod
    def _disarm_code(sh: Shared, fres: str) -> str:
        if fres.startswith("reject:"):
            return fres[7:]
        if fres == "report:failed":
            return "disarm_failed"
        return "in_error" if sh.state == ERROR else "ok"

    def _topology_down(self, sh: Shared, p: Proc, procs) -> Steps:
        if p.pc == "start":
            if sh.robot_stopping:
                return self._done("topology stopped because the robot stops: not a failure", sh, p, "ok")
            return [("topology supervisor stopped (robot not stopping)", sh, p._replace(pc="rec"))]
        if p.pc == "rec":
            return self._look_up(sh._replace(faulted=True), p, "topology_down looks the robot up",
                                 self._call_fire(p, Event.TOPOLOGY_DOWN, "fired"))
        if p.pc == "fired":
            return self._done("topology_down", sh, p, "ok" if not p.fres.startswith("reject:") else p.fres[7:])
        raise AssertionError(p.pc)

    # -- routing (safety/_routing.py): the flagged commands run on their own thread
    def _routed_arm(self, sh: Shared, p: Proc, procs) -> Steps:
        if p.pc == "start":
            return self._look_up(sh, p, "looks the robot up", p._replace(pc="pre"))
        if p.pc == "pre":
            if self.new and (sh.robot_stopping or sh.ctl_stopping):
                return self._done("Routing.arm: robot stopping", sh, p, "stopping")
            reject = step(sh.state, Event.ARM).reject
            if reject is not None:
                return self._done(f"Routing.arm pre-check in {sh.state}", sh, p, reject)
            return [(f"Routing.arm pre-check: {sh.state} admits arm", sh, p._replace(pc="exec"))]
        if p.pc == "exec":
            return self._admit(sh, p, arm=True)
        if p.pc == "cmd":
            if p.pid in sh.cancelled:
                return [("arm command: cancelled before its flip", sh,
                         p._replace(pc="cmd_end", exc="command_cancelled"))]
            return [("arm command thread flips", sh, self._call_fire(p, Event.ARM, "cmd_fired"))]
        if p.pc == "cmd_fired":
            if p.fres == "accepted":
                return [("arm command flipped", sh, p._replace(pc="cmd_end", flipped=True))]
            return [(f"arm command's flip refused ({p.fres[7:]})", sh, p._replace(pc="cmd_end", exc=p.fres[7:]))]
        if p.pc == "cmd_end":
            return self._command_ends(sh, p)
        if p.pc == "res":
            if p.flipped:
                return self._done("routed arm", sh, p, "ok")
            if p.exc in SUPERSEDED or (self.new and p.exc == "stopping"):
                return self._done("routed arm superseded", sh, p, p.exc)
            if "code_translation" in self.without:
                # The command's own exception, passed on untranslated: not a code.
                return self._done("routed arm passes its command's exception on", sh, p,
                                  f"{p.exc}: raised in the command thread")
            return [("arm command failed before the flip: fire arm_command_failed", sh,
                     self._call_fire(p, Event.ARM_COMMAND_FAILED, "rfail_done"))]
        if p.pc == "rfail_done":
            return self._done("routing failure", sh, p, "arm_command_failed")
        raise AssertionError(p.pc)

    def _routed_disarm(self, sh: Shared, p: Proc, procs) -> Steps:
        if p.pc == "start":
            return self._look_up(sh, p, "looks the robot up", p._replace(pc="pre"))
        if p.pc == "pre":
            if self.new and (sh.robot_stopping or sh.ctl_stopping):
                return [("Routing.disarm: robot stopping, joins the stop's disarm", sh, p._replace(pc="join"))]
            reject = step(sh.state, Event.DISARM).reject
            if reject is not None:
                return self._done(f"Routing.disarm pre-check in {sh.state}", sh, p, reject)
            return [(f"Routing.disarm pre-check: {sh.state} admits disarm", sh, p._replace(pc="exec"))]
        if p.pc == "join":
            # N3: a routed disarm that meets a stop awaits the stop's own disarm.
            if not sh.stop_done:
                return []
            code = {"ok": "ok", "failed": "disarm_failed", None: "stopping"}[sh.stop_report]
            return self._done("joined the stop's disarm", sh, p, code)
        if p.pc == "exec":
            return self._admit(sh, p, arm=False)
        if p.pc == "cmd":
            who = "the caller flips" if self.fast else "disarm command thread flips"
            return [(who, sh, self._call_fire(p, Event.DISARM, "cmd_fired"))]
        if p.pc == "cmd_fired":
            code = self._disarm_code(sh, p.fres)
            then = "cmd_start" if self.fast else "cmd_end"
            where = "on the caller's thread" if self.fast else "on the command thread"
            if p.fres.startswith("reject:"):
                return [(f"disarm flip refused {where} ({code})", sh, p._replace(pc=then, exc=code))]
            return [(f"disarm flipped {where} ({code})", sh, p._replace(
                pc=then, flipped=True, exc=None if code == "ok" else code))]
        if p.pc == "cmd_start":
            # N5, under the robot's lock: the command thread starts now, for what is
            # left of the command; once the stop has begun it runs on the caller's
            # thread instead (the stop may have listed the threads it joins).
            if sh.robot_stopping and "inline_when_stopping" not in self.without:
                return [("robot stopping: the command's rest runs on the caller's thread", sh,
                         p._replace(pc="cmd_end"))]
            started = sh._replace(orphan=sh.orphan or sh.joins is not None)
            return [("the command thread starts (the flip is done)", started, p._replace(pc="cmd_end", thread="cmd"))]
        if p.pc == "cmd_end":
            return self._command_ends(sh, p)
        if p.pc == "res":
            if p.flipped:
                return self._done("routed disarm", sh, p, p.exc or "ok")
            if p.exc in SUPERSEDED:
                return self._done("routed disarm superseded", sh, p, p.exc)
            return [("disarm command failed before the flip: fire disarm_command_failed", sh,
                     self._call_fire(p, Event.DISARM_COMMAND_FAILED, "rfail_done"))]
        if p.pc == "rfail_done":
            return self._done("routing failure", sh, p, "disarm_command_failed")
        raise AssertionError(p.pc)

    def _admit(self, sh: Shared, p: Proc, *, arm: bool) -> Steps:
        """``robot.execute`` of the flagged command: one atomic step under the robot's lock."""
        what = "arm" if arm else "disarm"
        if sh.robot_stopping:
            if not self.new:
                return [(f"execute({what}): robot stopping, refused not_allowed", sh,
                         p._replace(pc="res", exc="not_allowed"))]
            if arm:
                return self._done(f"execute({what}): robot stopping", sh, p, "stopping")
            return [("execute(disarm): robot stopping, joins the stop's disarm", sh, p._replace(pc="join"))]
        if (sh.leaving and "leaving_check" not in self.without) or sh.state == DISARMING:
            return self._done(f"execute({what}): robot disarming", sh, p, "already_disarming")
        if sh.state == ERROR:
            return self._done(f"execute({what}): robot in error", sh, p, "already_in_error")
        if arm:
            if self.new and sh.running:
                # N4: another arm (or a disarm finishing) is in flight.
                return self._done("execute(arm): a flagged command is in flight", sh, p, "busy")
            if self.new and sh.state == ARMED:
                return self._done("execute(arm): already armed", sh, p, "already_armed")  # N4
            # Old: the arm command is allowed in 'disarmed' only, and a running command
            # shows the robot as 'executing'.
            admitted = not sh.running and sh.state == DISARMED
        else:
            # The disarm command is admitted by the state underneath 'executing' too.
            admitted = bool(sh.running) or sh.state != DISARMED
            if self.new and not admitted:
                return self._done("execute(disarm): already disarmed", sh, p, "already_disarmed")
        if not admitted:
            shown = "executing" if sh.running else sh.state
            return [(f"execute({what}): not allowed in {shown!r}", sh, p._replace(pc="res", exc="not_allowed"))]
        sh = sh._replace(running=sh.running | {p.pid}, arm_cmds=sh.arm_cmds | ({p.pid} if arm else set()),
                         admitted_while_disarming=sh.admitted_while_disarming or sh.leaving or sh.state == DISARMING)
        if not arm and self.fast:
            # N5: admitted; the flip comes next on the caller's own thread.
            return [("execute(disarm): admitted; the caller flips before any command thread", sh,
                     p._replace(pc="cmd", ran=True))]
        return [(f"execute({what}): admitted, command thread starts", sh,
                 p._replace(pc="cmd", thread="cmd", ran=True))]

    @staticmethod
    def _command_ends(sh: Shared, p: Proc) -> Steps:
        sh = sh._replace(running=sh.running - {p.pid}, arm_cmds=sh.arm_cmds - {p.pid},
                         cancelled=sh.cancelled - {p.pid})
        return [("command thread ends; the caller wakes", sh, p._replace(pc="res", thread="main"))]

    # -- robot.stop() ----------------------------------------------------------
    def _stop(self, sh: Shared, p: Proc, procs) -> Steps:
        if p.pc == "start":
            return [("robot.stop(): sets the robot's stopping flag", sh._replace(robot_stopping=True),
                     p._replace(pc="s1"))]
        if p.pc == "s1":
            if not sh.registered:
                return [("robot already forgotten", sh, p._replace(pc="s3"))]
            if not self.new:
                return [("teardown: the robot is still ours", sh, p._replace(pc="s2"))]
            if sh.lock is not None:
                return []
            # N1: marked stopping under the write lock before anything else; the stop
            # has begun from here.
            return [("stop_robot marks the robot stopping under the write lock",
                     sh._replace(ctl_stopping=True, stop_begun=True), p._replace(pc="s2"))]
        if p.pc == "s2":
            if not self.new:
                if not sh.registered:
                    return [("stop_robot: not registered (logged)", sh, p._replace(pc="s3"))]
                sh = sh._replace(stop_begun=True)  # stop_robot has begun
            if sh.state == ARMED:
                return [("_shutdown_one: armed, fires controller_shutdown", sh,
                         self._call_fire(p, Event.CONTROLLER_SHUTDOWN, "s2w" if self.new else "drop"))]
            if not self.new and sh.state != DISARMING:
                return [(f"_shutdown_one: {sh.state}, nothing to do", sh, p._replace(pc="drop"))]
            return [(f"_shutdown_one: {sh.state}, waits for any run in flight", sh, p._replace(pc="s2w", fres=""))]
        if p.pc == "s2w":
            if not sh.run_done or (self.new and sh.lock is not None):
                return []
            if not self.new:
                return [("the stop's disarm is over", sh, p._replace(pc="drop"))]
            report = (p.fres[7:] if p.fres.startswith("report:") else sh.last_report)
            sh = sh._replace(stop_done=True, stop_report=report)
            if sh.state in (DISARMED, ERROR):
                return [(f"N2: {sh.state} is safe or fault: the robot is forgotten", sh._replace(registered=False),
                         p._replace(pc="s3"))]
            return [(f"N2: still {sh.state}: kept registered, logged", sh, p._replace(pc="s3"))]
        if p.pc == "drop":
            return [(f"the controller forgets the robot (state {sh.state})", sh._replace(registered=False),
                     p._replace(pc="s3"))]
        if p.pc == "s3":
            # Under the robot's lock: cancel the running commands and list the command
            # threads to join (a command running on its caller's thread has none).
            joins = frozenset(q.pid for q in procs if q.pid in sh.running and q.thread == "cmd")
            return [("cancels running commands, lists their threads", sh._replace(
                cancelled=sh.cancelled | sh.running, joins=joins), p._replace(pc="s3w"))]
        if p.pc == "s3w":
            if sh.running & (sh.joins or frozenset()):
                return []
            return self._done("command threads joined; stop", sh, p, "ok")
        raise AssertionError(p.pc)

    # -- controller.shutdown(): atexit, or a signal on another request's thread ---
    def _shutdown(self, sh: Shared, p: Proc, procs) -> Steps:
        if p.pc == "start":
            out: Steps = [("controller.shutdown() on its own thread", sh, p._replace(pc="h1"))]
            active = any(q.kind == "shutdown" and q.pc not in ("start", "done") for q in procs)
            for q in procs:
                if q.done or q.kind == "shutdown" or q.pc == "start":
                    continue
                if active:
                    out.append((f"a signal on p{q.pid}'s thread during a shutdown: ignored", sh,
                                p._replace(pc="done", code="ok")))
                    break
                out.append((f"a signal interrupts p{q.pid}'s thread; shutdown runs on it", sh,
                            p._replace(pc="h1", host=q.pid)))
            return out
        me = tid(p)
        if p.pc == "h1":
            if not sh.registered:
                return self._done("shutdown: robot not registered", sh, p, "ok")
            if (sh.lock == me or sh.driver == me) and "signal_reentry_check" not in self.without:
                return [("_shutdown_one: interrupted its own thread's write/disarm; runs callbacks again", sh,
                         p._replace(pc="hre", myrun=sh.run_id))]
            if sh.state == DISARMING:
                return [("_shutdown_one: disarming, waits for the run", sh, p._replace(pc="hw"))]
            if sh.state != ARMED:
                return self._done(f"_shutdown_one: {sh.state}, nothing to do", sh, p, "ok")
            return [("_shutdown_one: armed, fires controller_shutdown", sh,
                     self._call_fire(p, Event.CONTROLLER_SHUTDOWN, "hdone"))]
        if p.pc == "hre":
            sh, outcome = self._ran_callbacks(sh)
            if sh.lock == me:
                return self._done(f"callbacks again: {outcome}", sh, p, "ok")
            return [(f"callbacks again: {outcome}", sh, p._replace(pc="hfin", fres=outcome))]
        if p.pc == "hfin":
            if sh.lock is not None:
                return []
            label = f"finishes run {p.myrun}"
            if sh.run_id == p.myrun and sh.state == DISARMING:
                ev = Event.CALLBACKS_OK if p.fres == "ok" else Event.CALLBACKS_FAILED
                target = step(DISARMING, ev).target.value
                sh = self._commit(sh, target)
                label += f": disarming -> {target}"
            return self._done(label, sh, p, "ok")
        if p.pc == "hw":
            if not sh.run_done:
                return []
            return self._done("the run it waited for is over", sh, p, "ok")
        if p.pc == "hdone":
            return self._done("shutdown", sh, p, "ok")
        raise AssertionError(p.pc)


    # -- the guardian: the robot process is gone -----------------------------
    def _process_lost(self, sh: Shared, p: Proc, procs) -> Steps:
        if p.pc == "start":
            return [("the robot process dies; the guardian sees its control connection close",
                     sh._replace(dead=True, faulted=True), p._replace(pc="g1"))]
        if p.pc == "g1":
            # The guardian's mirror is the last state the robot reported, written under
            # the write lock before each commit was published: the committed state.
            src = sh.state
            if "guardian_acts" in self.without:
                return self._done("guardian: does nothing", sh, p, "ok")
            if not self.new:
                # Old rule, decided by hand: armed or disarming -> every callback, then
                # disarmed when they all succeeded, else error.
                if src not in (ARMED, DISARMING):
                    return self._done(f"guardian: robot was {src}, nothing to do", sh, p, "ok")
                sh, outcome = self._ran_callbacks(sh)
                target = DISARMED if outcome == "ok" else ERROR
                return self._done(f"guardian: callbacks {outcome}, commits {src} -> {target}",
                                  self._commit(sh, target), p, "ok")
            return self._guardian_decides(sh, p)
        if p.pc == "g2":
            sh, outcome = self._ran_callbacks(sh)
            target = LOST.after_callbacks(p.ftarget, outcome == "ok")
            return self._done(f"guardian: callbacks {outcome}, {p.ftarget} -> {target}",
                              self._commit(sh, target), p, "ok")
        raise AssertionError(p.pc)

    def _guardian_decides(self, sh: Shared, p: Proc) -> Steps:
        """The guardian's decision, by the functions the guardian itself runs
        (``beambots.guardian._decide``): a pending step counts as committed, then the
        ``process_lost`` cell of that state, a transient target committed first."""
        src, pending = sh.state, sh.pending
        if pending is not None and pending[0] == src:
            sh = self._commit(sh._replace(pending=None), pending[1])
            src = sh.state
        plan = LOST.lost(src)
        if plan.target is None or not plan.acts:
            return self._done(f"guardian: robot was {src}, {GUARDIAN} does nothing", sh, p, "ok")
        if plan.transient:
            return [(f"guardian: {GUARDIAN} in {src} -> {plan.target}, runs the callbacks",
                     self._commit(sh, plan.target), p._replace(pc="g2", ftarget=plan.target))]
        if LOST.run_callbacks in plan.actions:
            sh, outcome = self._ran_callbacks(sh)
            label = f"guardian: callbacks {outcome}, {GUARDIAN} {src} -> {plan.target}"
        else:
            label = f"guardian: {GUARDIAN} in {src} -> {plan.target}"
        return self._done(label, self._commit(sh, plan.target), p, "ok")


def combinations(max_requests: int = 3, *, guardian: bool = False) -> list[tuple[str, ...]]:
    """Every multiset of 1..``max_requests`` request kinds (order does not matter:
    every interleaving is explored). With ``guardian``, each combination is the
    robot process dying (``process_lost``) plus up to ``max_requests - 1`` requests
    it interrupts."""
    if guardian:
        return [(GUARDIAN,)] + [(GUARDIAN,) + c for c in combinations(max_requests - 1)]
    out: list[tuple[str, ...]] = []
    for n in range(1, max_requests + 1):
        out.extend(itertools.combinations_with_replacement(KINDS, n))
    return out
