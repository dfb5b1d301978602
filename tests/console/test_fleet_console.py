"""``beambots console --fleet URL``: fleet robots (real Mosquitto, simulated robot processes) in the browser."""

from __future__ import annotations

import pytest
from robots import ConsoleProcess

from beambots.fleet import FleetClient, LocalBroker
from beambots.fleet._sim import SimProcess

# A real Mosquitto (.ci/run installs it); without one, LocalBroker fails naming it: never skipped.
pytestmark = pytest.mark.slow


@pytest.fixture
def broker():
    with LocalBroker() as b:
        yield b


@pytest.fixture
def fleet_console(env, broker):
    c = ConsoleProcess(env, "--fleet", broker.url)
    yield c
    c.stop()


@pytest.fixture
def sim(broker, env):
    sims: list[SimProcess] = []

    def _sim(serial: str) -> SimProcess:
        # Fleet robots only: their operator sockets are off, so they are not also local robots.
        s = SimProcess(broker.url, serial, env=dict(env, BEAMBOTS_OPERATOR="off"))
        sims.append(s)
        return s

    yield _sim
    for s in sims:
        s.stop()


def test_fleet_robots_are_shown_and_operated(browser, fleet_console, sim, broker, spawn, shot):
    a = sim("fleet-a")
    spawn("local-b")
    context = browser.new_context(viewport={"width": 1280, "height": 760})
    page = context.new_page()
    page.goto(fleet_console.url)
    card = page.locator('[data-robot="fleet-a"]')
    page.wait_for_selector('[data-robot="fleet-a"][data-safety-state="disarmed"]')
    assert "fleet beambots/fleet-a" in card.inner_text()
    card.get_by_role("button", name="Arm", exact=True).click()
    page.wait_for_selector('[data-robot="fleet-a"][data-safety-state="armed"]')
    card.get_by_role("button", name="Disarm", exact=True).click()
    page.wait_for_selector('[data-robot="fleet-a"][data-safety-state="disarmed"]')
    assert len(a.callbacks(2)) == 2  # both servos' disarm callbacks ran

    # Disarm all holds the fleet e-stop: the fleet robot disarms and refuses arm until released.
    card.get_by_role("button", name="Arm", exact=True).click()
    page.wait_for_selector('[data-robot="fleet-a"][data-safety-state="armed"]')
    page.locator('[data-robot="local-b"][data-safety-state="disarmed"]').get_by_role(
        "button", name="Arm", exact=True).click()
    page.wait_for_selector('[data-robot="local-b"][data-safety-state="armed"]')
    page.get_by_role("button", name="Disarm all").click()
    page.wait_for_selector('[data-robot="fleet-a"][data-safety-state="disarmed"]')
    page.wait_for_selector('[data-robot="local-b"][data-safety-state="disarmed"]')
    page.wait_for_selector("#notice:has-text('Fleet e-stop held')")
    card.get_by_role("button", name="Arm", exact=True).click()
    page.wait_for_selector('[data-robot="fleet-a"] .outcome[data-ok="false"]')
    assert "[fleet_estop]" in card.locator(".outcome").inner_text()
    shot(page, "fleet")
    with FleetClient(broker.url) as fc:
        fc.release(operator="test", reason="done", wait=30)

    a.kill()  # its last will: CONNECTION_BROKEN
    page.wait_for_selector('[data-robot="fleet-a"][data-safety-state="gone"]')
    assert "CONNECTION_BROKEN" in card.get_by_role("status").first.inner_text()
    context.close()


def test_unreachable_fleet_is_said_and_local_robots_stay(browser, env, spawn):
    c = ConsoleProcess(env, "--fleet", "mqtt://127.0.0.1:1")
    try:
        spawn("alone")
        context = browser.new_context()
        page = context.new_page()
        page.goto(c.url)
        page.wait_for_selector('[data-robot="alone"][data-safety-state="disarmed"]')
        assert "fleet at mqtt://127.0.0.1:1" in page.locator("#notice").inner_text()
        context.close()
    finally:
        c.stop()
