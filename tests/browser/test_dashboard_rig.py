"""Rig controls in headless Chromium against the real daemon on the twin (issue 17): jogs that
add up, the racks' slide and homing, labels that name the actuator and the unit."""

from __future__ import annotations

import asyncio
import re
import time
from typing import Any

import pytest
from playwright.async_api import Browser, Page

from support.browser import Console, open_dashboard, rest, status
from support.daemon import DaemonProcess

pytestmark = [pytest.mark.browser, pytest.mark.slow]

MM_PER_COUNT = 0.02  # the daemon's default (Settings.mm_per_count)


async def wait_sample(daemon: DaemonProcess, predicate: Any, what: str,
                      timeout_s: float = 30) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    sample: dict[str, Any] | None = None
    while time.monotonic() < deadline:
        sample = status(daemon)["rig"]["latest_sample"]
        if sample and predicate(sample):
            return sample
        await asyncio.sleep(0.1)
    raise AssertionError(f"{what}: last sample {sample}")


async def straight_and_home(daemon: DaemonProcess) -> None:
    """Leave the rig as the next test expects it: actuators at 0, racks homed at the base."""
    for actuator in ("A", "B"):
        assert rest(daemon, "POST", "/api/rig/move",
                    json={"actuator": actuator, "target": 0, "wait": True}).status_code == 200
    answer = rest(daemon, "POST", "/api/rig/home", json={"side": "B", "wait": True})
    assert answer.status_code == 200, answer.text


async def test_three_quick_jogs_add_up_to_their_sum(browser: Browser,
                                                    daemon: DaemonProcess) -> None:
    console = Console()
    page = await open_dashboard(browser, daemon, console)
    await wait_sample(daemon, lambda s: s["ma_steps"] == 0 and not s["moving"], "A at 0")
    jog = page.locator('.act[data-actuator="A"] [data-jog="100"]')
    # Three clicks while the first motion is still going: each adds to the last target.
    for _ in range(3):
        await jog.click()
    sample = await wait_sample(daemon, lambda s: not s["moving"] and s["ma_steps"] >= 100,
                               "A jogged")
    await page.wait_for_timeout(600)  # any late MOVE would have landed by now
    sample = await wait_sample(daemon, lambda s: not s["moving"], "A still")
    assert sample["ma_steps"] == 300
    assert await page.locator("#target-A").input_value() == "300"
    # And back down: two quick −100 from the last target.
    down = page.locator('.act[data-actuator="A"] [data-jog="-100"]')
    await down.click()
    await down.click()
    await page.wait_for_timeout(600)
    sample = await wait_sample(daemon, lambda s: not s["moving"], "A still")
    assert sample["ma_steps"] == 100
    await straight_and_home(daemon)
    assert console.errors == []


async def test_every_rig_button_names_its_actuator_and_unit(browser: Browser,
                                                            daemon: DaemonProcess) -> None:
    page = await open_dashboard(browser, daemon)
    for actuator in ("A", "B"):
        jogs = page.locator(f'.act[data-actuator="{actuator}"] [data-jog]')
        texts = [t.strip() for t in await jogs.all_inner_texts()]
        assert texts == [f"{actuator} −100 steps", f"{actuator} −10 steps",
                         f"{actuator} +10 steps", f"{actuator} +100 steps"]
        move = page.locator(f'form.move[data-actuator="{actuator}"] button')
        assert re.fullmatch(rf"Move {actuator} to target \(steps\)", await move.inner_text())
    assert await page.locator("#btn-home").inner_text() == "A and B to 0 steps"
    # Tooltips say it too, and survive the status poll (which sets the e-stop's titles).
    await page.wait_for_timeout(1500)
    jog = page.locator('.act[data-actuator="B"] [data-jog="-10"]')
    assert await jog.get_attribute("title") == "actuator B: 10 steps less than its last target"
    await page.wait_for_selector("#home-B:not([hidden])")
    for side, words in (("L", "left rack L"), ("R", "right rack R"), ("B", "both racks")):
        assert words in await page.locator(f"#slide-{side}").inner_text()
        assert "mm" in await page.locator(f"#slide-{side}").inner_text()
    assert "Home both racks" in await page.locator("#home-B").inner_text()


async def slide_from_the_form(page: Page, side: str, depth_mm: float) -> None:
    await page.fill("#slide-target", f"{depth_mm:.2f}")
    await page.click(f"#slide-{side}")
    await page.wait_for_selector("#rig-msg.ok")


async def test_slide_a_rack_zero_elsewhere_slide_back_out_and_home(browser: Browser,
                                                                   daemon: DaemonProcess) -> None:
    console = Console()
    page = await open_dashboard(browser, daemon, console)
    await page.wait_for_selector("#rack-controls:not([disabled])")
    # A section's depth from the preset list, for the left rack only.
    depths = rest(daemon, "GET", "/api/rig/geometry").json()["section_depths_mm"]
    await page.select_option("#slide-preset", index=2)  # 0 is "custom depth"
    assert (await page.locator("#slide-preset option:checked").inner_text()).startswith(
        "section 2 ")
    assert float(await page.input_value("#slide-target")) == pytest.approx(depths[1], abs=0.01)
    await page.click("#slide-L")
    want = round(depths[1] / MM_PER_COUNT)
    sample = await wait_sample(
        daemon, lambda s: not s["moving"] and abs(s["el_counts"] - want) <= 2, "L at section 2")
    assert sample["er_counts"] == 0  # the right rack stayed
    shown = f"{sample['el_counts'] * MM_PER_COUNT:.2f} mm"
    await page.wait_for_function(f"document.querySelector('#rack-L').textContent === '{shown}'")
    # Zero there (the dialog asks first), then slide back out: a negative depth, accepted.
    await page.click("#btn-zero")
    await page.click("#zero-confirm")
    await wait_sample(daemon, lambda s: abs(s["el_counts"]) <= 1, "zeroed")
    await slide_from_the_form(page, "L", -depths[1])
    sample = await wait_sample(daemon, lambda s: not s["moving"] and s["el_counts"] < -want + 3,
                               "left rack back out")
    assert "range" not in await page.locator("#rig-msg").inner_text()
    # Both racks to a depth, then home both: the encoders count from the switches again.
    await slide_from_the_form(page, "B", 5.0)
    await wait_sample(daemon, lambda s: not s["moving"] and s["er_counts"] > 200, "both slid")
    await page.click("#home-B")
    sample = await wait_sample(daemon, lambda s: s["homed_l"] and s["homed_r"], "homed")
    assert (sample["el_counts"], sample["er_counts"]) == (0, 0)
    await page.wait_for_function(
        "document.querySelector('#rack-homed').textContent === 'both homed'")
    assert await page.locator("#rack-L").inner_text() == "0.00 mm"
    assert console.errors == []


async def test_rack_controls_are_off_while_the_estop_is_latched(browser: Browser,
                                                                daemon: DaemonProcess) -> None:
    page = await open_dashboard(browser, daemon)
    await page.wait_for_selector("#rack-controls:not([disabled])")
    await page.click("#estop")
    await page.wait_for_selector("#estop-banner:not(.hidden)")
    for selector in ("#slide-L", "#slide-B", "#home-B", '.act[data-actuator="B"] [data-jog="10"]'):
        assert await page.locator(selector).is_disabled(), selector
    # Refused by the daemon too, not only greyed out.
    answer = rest(daemon, "POST", "/api/rig/home", json={"side": "B"})
    assert answer.status_code == 409 and "e-stop" in answer.json()["detail"]
    await page.click("#estop-reset")
    await page.wait_for_selector("#estop-banner.hidden", state="attached")
    assert not await page.locator("#home-B").is_disabled()
