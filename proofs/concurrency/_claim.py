"""Who runs a disarm request that missed its deadline: the robot's two runners, as a model.

With the guardian on, a disarm's callbacks run in the guardian; a request the guardian
does not acknowledge in time (stopped, hung, starved) runs in the robot process
instead. Two runners must never drive the same callbacks at once. This model checks
the arbitration between them (``guardian/_runner.py``, ``guardian/_server.py``,
``guardian/_claim.py``) over every interleaving of the robot's and the guardian's
steps, with the guardian scheduled arbitrarily late (a stopped process is one that
takes no step) and the robot's deadlines firing at any point before an answer:

* **spawned**: the robot SIGKILLs and reaps its own guardian before it acts, then
  reads what the dead guardian left in the socket (the protocol since stop 29);
* **shared, old**: a guardian the robot cannot kill; at the deadline the robot closed
  the connection and ran the callbacks in-process;
* **shared, claim**: the request's claim byte (one byte in a pipe both read, taken
  atomically by exactly one of them): the guardian takes it before ``accepted``, the
  robot before it runs anything; the robot that lost it waits for the guardian's
  answer and, with none by the answer deadline, reports every callback failed.

The shared guardian may also die at any step (its connection closes then). A read of
one byte from a pipe, and a send into a socket whose peer may have closed it, are each
one atomic step, as the kernel makes them. A guardian can also stop for good at any
step (it then takes none, unless the robot kills it), so a protocol that waits on it
without a bound deadlocks in the model. Not modelled: the callbacks' outcomes (the
safety state machine's part, modelled in :mod:`._protocol`) and more than one request
per connection (a connection carries one outstanding disarm; a new one has a new claim).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import NamedTuple

from ._search import Result, explore

MODES = ("spawned", "shared_old", "shared_claim")

INVARIANTS = {
    "never_two_runners_at_once": "the guardian and the robot process never run the callbacks at the same time",
    "a_guardian_report_means_it_ran": "a report the robot takes from the guardian is of a run the guardian made",
    "twice_only_after_a_death": "the callbacks run in both processes only when the guardian died after it "
                                "started them (a re-run is the fail-safe side, never concurrent)",
    "every_disarm_ends": "the robot's disarm always ends: with a report, its own run, or every callback failed",
}


class S(NamedTuple):
    r: str = "sent"              # the robot's disarming thread
    g: str = "pending"           # the guardian's runner thread for this connection
    byte: bool = True            # the claim byte is in the pipe (armed before the request was sent)
    buf: tuple[str, ...] = ()    # what the guardian sent that the robot has not read (accepted, result)
    accepted: bool = False       # the robot read the guardian's accepted
    r_closed: bool = False       # the robot closed its end (the guardian's sends fail from then on)
    g_closed: bool = False       # the guardian's end closed (it died)
    g_ran: bool = False          # the guardian started the callbacks
    r_ran: bool = False          # the robot started them in-process
    g_died_after_run: bool = False


class ClaimModel:
    """One disarm request on one runner connection, in mode ``mode`` (:data:`MODES`)."""

    def __init__(self, mode: str) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; expected one of {MODES}")
        self.mode = mode

    def initial(self) -> Iterable[S]:
        return [S()]

    # ------------------------------------------------------------------ the guardian
    def _guardian(self, s: S) -> Iterable[tuple[str, S]]:
        if s.g == "pending":  # reads the request line (it was sent before anything else)
            if self.mode == "shared_claim":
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
        if s.g in ("pending", "took", "running"):
            # Stopped for good (SIGSTOP, a hang): it takes no step again unless killed.
            yield f"guardian stops for good ({s.g})", s._replace(g="hung:" + s.g)
            if self.mode != "spawned":
                # A shared guardian can also die at any point (a crash, its operator's kill).
                yield f"shared guardian dies ({s.g})", self._dies(s)

    @staticmethod
    def _dies(s: S) -> S:
        return s._replace(g="dead", g_closed=True, g_died_after_run=s.g_died_after_run or _running(s))

    # ------------------------------------------------------------------ the robot
    def _robot(self, s: S) -> Iterable[tuple[str, S]]:
        head = s.buf[0] if s.buf else None
        if s.r == "sent":
            if head == "accepted":
                yield "robot reads accepted", s._replace(r="waiting", buf=s.buf[1:], accepted=True)
            elif s.g_closed:
                yield "robot sees the connection closed before accepted", s._replace(r="in_process", r_ran=True,
                                                                                     r_closed=True)
            yield "robot's acknowledgement deadline passes", s._replace(r="deadline")
        elif s.r == "waiting":
            if head == "result":
                yield "robot reads the result", s._replace(r="done_guardian", buf=s.buf[1:])
            elif s.g_closed:
                yield "robot sees the connection closed after accepted: runs them again", s._replace(
                    r="in_process", r_ran=True, r_closed=True)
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
                yield "robot sees the taker's connection closed: runs them again", s._replace(
                    r="in_process", r_ran=True, r_closed=True)
            yield "robot's answer deadline passes: every callback failed, none run", s._replace(
                r="done_failed", r_closed=True)
        elif s.r == "in_process":
            yield "robot's in-process run ends", s._replace(r="done_in_process")

    def _at_deadline(self, s: S) -> Iterable[tuple[str, S]]:
        if self.mode == "spawned":
            # SIGKILL and reap first; then what the dead guardian left decides.
            dead = s._replace(g="dead", g_closed=True, r_closed=True,
                              g_died_after_run=s.g_died_after_run or _running(s))
            if "result" in s.buf:
                yield "robot kills its guardian; the result it left stands", dead._replace(r="done_guardian")
            else:
                yield "robot kills its guardian, runs them in-process", dead._replace(r="in_process", r_ran=True)
        elif self.mode == "shared_old":
            yield "robot closes the connection, runs them in-process", s._replace(r="in_process", r_ran=True,
                                                                                   r_closed=True)
        elif s.byte:
            yield "robot takes the claim byte, closes, runs them in-process", s._replace(
                r="in_process", r_ran=True, r_closed=True, byte=False)
        else:
            yield "robot finds the claim taken: waits for the guardian's answer", s._replace(r="wait_taken")

    # ------------------------------------------------------------------ the system
    def successors(self, s: S) -> Iterable[tuple[str, S]]:
        yield from self._guardian(s)
        if not s.r.startswith("done"):
            yield from self._robot(s)

    def violations(self, s: S) -> Iterable[str]:
        if _running(s) and s.r == "in_process":
            yield "never_two_runners_at_once"
        if s.r == "done_guardian" and not s.g_ran:
            yield "a_guardian_report_means_it_ran"
        if s.g_ran and s.r_ran and not s.g_died_after_run:
            yield "twice_only_after_a_death"

    def final_violations(self, s: S) -> Iterable[str]:
        if not s.r.startswith("done"):
            yield "every_disarm_ends"


def _running(s: S) -> bool:
    """The guardian is driving the callbacks (a stopped one mid-run still is: it goes on
    when it wakes)."""
    return s.g in ("running", "hung:running")


def check_claim(mode: str) -> Result:
    """Every interleaving of one late disarm in ``mode``; the invariants it breaks."""
    return explore(ClaimModel(mode))
