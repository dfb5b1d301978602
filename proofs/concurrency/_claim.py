"""Who drives a robot's disarm callbacks, the guardian or the robot process: a model.

With the guardian on, a disarm's callbacks run in the guardian; a request the guardian
does not acknowledge in time (stopped, hung, starved) runs in the robot process
instead. The guardian also runs them on its own, for a robot it finds lost (or for
every robot when it stops). Two runners must never drive the same callbacks at once.
This model checks the arbitration (``guardian/_runner.py``, ``guardian/_server.py``,
``guardian/_claim.py``) for one disarm request on one runner connection plus the
guardian's own run for the robot, over every interleaving of the robot's and the
guardian's atomic steps. The guardian is scheduled arbitrarily late (a stopped
process takes no step), may find the robot lost at any point (rightly or not: a
starved robot looks lost), and the robot's deadlines fire at any point before an
answer. Four protocols:

* **spawned**: the robot SIGKILLs and reaps its own guardian before it runs anything
  itself, then reads what the dead guardian left in the socket (since stop 29);
* **shared, old**: a guardian the robot cannot kill; at the deadline the robot closed
  the connection and ran the callbacks in-process;
* **shared, claim**: the request's claim byte (one byte in a pipe both read, taken
  atomically by exactly one of them): the guardian takes it before ``accepted``, the
  robot before it runs anything; the robot that lost it waits for the guardian's
  answer and, with none by the answer deadline, reports every callback failed;
* **shared, claim and lock**: the claim, and the drive lock (``flock``) held by
  whichever runs the callbacks outside the request: the robot's in-process run, the
  guardian's run for a lost robot. Each waits for the other, boundedly: past the
  bound the robot reports every callback failed, and the guardian runs anyway only
  when the robot is stopped for good in the middle of its own run.

A shared guardian may also die at any step (its connections close, its lock is
released). A read of one byte from a pipe, a send into a socket whose peer may have
closed it, and a try of ``flock`` are each one atomic step, as the kernel makes them.
Either process can stop for good: the guardian at any step (unless the robot kills
it), the robot in the middle of its in-process run. A stopped process that resumes is
not modelled: the one documented case where both may drive (a robot stopped in its
own run past the bound, which the guardian runs beside, resumes) is exactly that.
Not modelled: the callbacks' outcomes (the safety state machine's part,
:mod:`._protocol`), more than one request per connection (each has its own claim),
and the guardian's internal ordering of its request run before its loss run
(``_await_requests``: one process, one executor).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import NamedTuple

from ._search import Result, explore

MODES = ("spawned", "shared_old", "shared_claim", "shared_lock")

#: What each protocol breaks, every interleaving explored (``make model`` checks it).
EXPECTED: dict[str, frozenset[str]] = {
    "spawned": frozenset(),
    "shared_old": frozenset({"never_two_runners_at_once", "twice_only_after_a_death"}),
    "shared_claim": frozenset({"never_two_runners_at_once"}),  # the guardian's own run beside the robot's
    "shared_lock": frozenset(),
}

INVARIANTS = {
    "never_two_runners_at_once": "the guardian (running the request or its own run for a lost robot, or stopped "
                                 "mid-run) and the robot's in-process run never overlap",
    "a_guardian_report_means_it_ran": "a report the robot takes from the guardian is of a run the guardian made",
    "twice_only_after_a_death": "the request's callbacks run in both processes only when the guardian died after "
                                "it started them (a re-run is the fail-safe side, never concurrent)",
    "every_disarm_ends": "the robot's disarm always ends: with a report, its own run, or every callback failed",
}


class S(NamedTuple):
    r: str = "sent"              # the robot's disarming thread
    g: str = "pending"           # the guardian's runner thread for this connection
    gl: str = "none"             # the guardian's own run for the robot: none, wants, running, anyway, done
    byte: bool = True            # the claim byte is in the pipe (armed before the request was sent)
    lock: str = ""               # who holds the drive lock: "", "r", "g"
    buf: tuple[str, ...] = ()    # what the guardian sent that the robot has not read (accepted, result)
    accepted: bool = False       # the robot read the guardian's accepted
    r_closed: bool = False       # the robot closed its end (the guardian's sends fail from then on)
    g_closed: bool = False       # the guardian's end closed (it died)
    g_alive: bool = True         # the guardian process exists
    g_hung: bool = False         # the guardian process is stopped for good
    r_hung: bool = False         # the robot is stopped for good in the middle of its in-process run
    g_ran: bool = False          # the guardian started the request's callbacks
    r_ran: bool = False          # the robot started them in-process
    g_died_after_run: bool = False


class ClaimModel:
    """One disarm request on one runner connection, in mode ``mode`` (:data:`MODES`)."""

    def __init__(self, mode: str) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; expected one of {MODES}")
        self.mode = mode
        self.claims = mode in ("shared_claim", "shared_lock")
        self.locks = mode == "shared_lock"

    def initial(self) -> Iterable[S]:
        return [S()]

    # ------------------------------------------------------------------ the guardian
    def _guardian(self, s: S) -> Iterable[tuple[str, S]]:
        if not s.g_alive or s.g_hung:
            return
        yield from self._request(s)
        yield from self._loss(s)
        if s.g in ("pending", "took", "running") or s.gl in ("wants", "running", "anyway"):
            yield f"guardian stops for good (request {s.g}, own run {s.gl})", s._replace(g_hung=True)
            if self.mode != "spawned":
                # A shared guardian can also die at any point (a crash, its operator's kill).
                yield f"shared guardian dies (request {s.g}, own run {s.gl})", self._dies(s)

    def _request(self, s: S) -> Iterable[tuple[str, S]]:
        if s.g == "pending":  # reads the request line (it was sent before anything else)
            if self.claims:
                if s.byte:
                    yield "guardian takes the claim byte", s._replace(g="took", byte=False)
                else:
                    yield "guardian finds the claim gone: drops the request", s._replace(g="dropped")
            else:
                yield "guardian reads the request", s._replace(g="took")
        elif s.g == "took":  # accepted goes before any callback starts
            if s.r_closed:
                yield "guardian's accepted fails (EPIPE): drops the request", s._replace(g="dropped")
            else:
                yield "guardian sends accepted", s._replace(g="running", buf=s.buf + ("accepted",), g_ran=True)
        elif s.g == "running":
            if s.r_closed:
                yield "guardian's callbacks end; its result fails (EPIPE)", s._replace(g="idle")
            else:
                yield "guardian's callbacks end; it sends its result", s._replace(g="idle", buf=s.buf + ("result",))

    def _loss(self, s: S) -> Iterable[tuple[str, S]]:
        if s.gl == "none":
            yield "guardian finds the robot lost (or stops): its own run for it", s._replace(gl="wants")
        elif s.gl == "wants":
            if not self.locks:
                yield "guardian runs the callbacks for the lost robot", s._replace(gl="running")
            elif s.lock == "":
                yield "guardian takes the drive lock, runs the callbacks for the lost robot", s._replace(
                    gl="running", lock="g")
            elif s.lock == "r" and s.r_hung:
                yield "guardian's wait for the drive lock passes (the robot is stopped in its run): runs anyway", \
                    s._replace(gl="anyway")
        elif s.gl in ("running", "anyway"):
            yield "guardian's own run ends", s._replace(gl="done", lock="" if s.lock == "g" else s.lock)

    @staticmethod
    def _dies(s: S) -> S:
        return s._replace(g="dead", gl="dead" if s.gl != "none" else "none", g_alive=False, g_closed=True,
                          lock="" if s.lock == "g" else s.lock,
                          g_died_after_run=s.g_died_after_run or s.g == "running")

    # ------------------------------------------------------------------ the robot
    def _local(self, s: S, label: str, **changes: object) -> tuple[str, S]:
        """The robot goes to run the callbacks itself (after taking the lock, with one)."""
        if self.locks:
            return label, s._replace(r="local", **changes)  # type: ignore[arg-type]
        return label, s._replace(r="in_process", r_ran=True, **changes)  # type: ignore[arg-type]

    def _robot(self, s: S) -> Iterable[tuple[str, S]]:
        head = s.buf[0] if s.buf else None
        if s.r == "sent":
            if head == "accepted":
                yield "robot reads accepted", s._replace(r="waiting", buf=s.buf[1:], accepted=True)
            elif s.g_closed:
                yield self._local(s, "robot sees the connection closed before accepted", r_closed=True)
            yield "robot's acknowledgement deadline passes", s._replace(r="deadline")
        elif s.r == "waiting":
            if head == "result":
                yield "robot reads the result", s._replace(r="done_guardian", buf=s.buf[1:])
            elif s.g_closed:
                yield self._local(s, "robot sees the connection closed after accepted: runs them again",
                                  r_closed=True)
            yield "robot's answer deadline passes", s._replace(r="deadline")
        elif s.r == "deadline":
            yield from self._at_deadline(s)
        elif s.r == "wait_taken":
            if head is not None:  # accepted, then the result
                if head == "result":
                    yield "robot reads the taken request's result", s._replace(r="done_guardian", buf=s.buf[1:])
                else:
                    yield "robot reads the taken request's accepted", s._replace(buf=s.buf[1:], accepted=True)
            elif s.g_closed:
                yield self._local(s, "robot sees the taker's connection closed: runs them again", r_closed=True)
            yield "robot's answer deadline passes: every callback failed, none run", s._replace(
                r="done_failed", r_closed=True)
        elif s.r == "local":
            if s.lock == "":
                yield "robot takes the drive lock, runs them in-process", s._replace(r="in_process", r_ran=True,
                                                                                     lock="r")
            elif s.lock == "g":
                yield "robot's wait for the drive lock passes: every callback failed, none run", s._replace(
                    r="done_failed")
        elif s.r == "in_process" and not s.r_hung:
            yield "robot's in-process run ends", s._replace(r="done_in_process", lock="" if s.lock == "r" else s.lock)
            yield "robot stops for good in the middle of its run", s._replace(r_hung=True)

    def _at_deadline(self, s: S) -> Iterable[tuple[str, S]]:
        if self.mode == "spawned":
            # SIGKILL and reap first; then what the dead guardian left decides.
            dead = self._dies(s)._replace(r_closed=True)
            if "result" in s.buf:
                yield "robot kills its guardian; the result it left stands", dead._replace(r="done_guardian")
            else:
                yield self._local(dead, "robot kills its guardian, runs them in-process")
        elif not self.claims:
            yield self._local(s, "robot closes the connection, runs them in-process", r_closed=True)
        elif s.byte:
            yield self._local(s, "robot takes the claim byte, closes, runs them in-process", r_closed=True,
                              byte=False)
        else:
            yield "robot finds the claim taken: waits for the guardian's answer", s._replace(r="wait_taken")

    # ------------------------------------------------------------------ the system
    def successors(self, s: S) -> Iterable[tuple[str, S]]:
        yield from self._guardian(s)
        if not s.r.startswith("done"):
            yield from self._robot(s)

    def violations(self, s: S) -> Iterable[str]:
        if _guardian_drives(s) and s.r == "in_process" and not s.r_hung:
            yield "never_two_runners_at_once"
        if s.r == "done_guardian" and not s.g_ran:
            yield "a_guardian_report_means_it_ran"
        if s.g_ran and s.r_ran and not s.g_died_after_run:
            yield "twice_only_after_a_death"

    def final_violations(self, s: S) -> Iterable[str]:
        if not s.r.startswith("done") and not s.r_hung:
            yield "every_disarm_ends"


def _guardian_drives(s: S) -> bool:
    """The guardian is driving the callbacks (a stopped one mid-run still is: it goes on
    when it wakes; a dead one is not)."""
    return s.g_alive and (s.g == "running" or s.gl in ("running", "anyway"))


def check_claim(mode: str) -> Result:
    """Every interleaving of one late disarm and the guardian's own run in ``mode``."""
    return explore(ClaimModel(mode))
