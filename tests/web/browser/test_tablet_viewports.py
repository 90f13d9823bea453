"""Every child's screen fits the tablets schools have: at each viewport the controls the child
needs (answer field, keypad, Check, the help panel's active content, the robot's caption) are
inside the viewport without scrolling, nothing scrolls sideways, touch targets are at least
44 x 44 CSS px and no text is under 16 px. One server and one page go through every screen
(the problem, each help activity, the pre/post test); at each, every viewport is measured and
photographed into ``artifacts/screenshots/``. The robot stays inside the viewport, and inside
its own picture, in every gesture it makes.

The hard group's level-5 problems have the largest long-division layouts: their screens (the
problem, a narrated worked example, a hint, the answer shown, a tutorial) are measured too, with
text measured as drawn (a grid shrunk to fit its panel shrinks its digits). Where such a grid
scrolls inside its panel, what counts is the part shown there, and a box to type into must be
shown whole."""

from __future__ import annotations

import re
from typing import Any

from playwright.sync_api import Page, expect

from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.content.division import long_division_layout
from atpomdp.tutoring.script import GESTURES

FAST_CAPTIONS = {"caption_ms_per_char": 2.0, "caption_min_ms": 120}
#: (width, height): landscape tablets, portrait tablets, a 7" tablet, a laptop.
VIEWPORTS = [(1024, 768), (1180, 820), (768, 1024), (800, 1280), (600, 960), (1366, 768)]
ANSWERING = ["#caption", "#expression", "#attempt-info", "#answer-input", ".key", "#enter-key"]
TESTING = [
    "#caption",
    "#test-progress",
    "#test-expression",
    "#test-working .box",
    "#test-answer-input",
    "#test-next",
    "#test-skip",
    ".key",
]
#: What the help panel shows that the child needs, by screen.
HELP_CONTENT = {
    "think-aloud": ["#help-content .help-title", "#help-content .help-text"],
    "hint": ["#help-content .help-title", "#help-content .help-text", "#help-content .division"],
    "worked-example": ["#help-content .help-title", "#help-content .division"],
    "tutorial": ["#help-content .help-title", "#help-content .division", "#box-input"],
    "tic-tac-toe": ["#help-content .help-title", ".ttt-cell"],
}

MEASURE = """(needed) => {
  window.scrollTo(0, 0);
  const vw = window.innerWidth, vh = window.innerHeight;
  const shown = (n) => {
    const r = n.getBoundingClientRect();
    const style = getComputedStyle(n);
    return r.width > 0 && r.height > 0 && style.visibility !== "hidden" && style.display !== "none";
  };
  const name = (n) => n.id ? "#" + n.id : n.className ? n.tagName.toLowerCase() + "." + String(n.className).split(" ")[0] + (n.dataset.key ? "[" + n.dataset.key + "]" : "") : n.tagName.toLowerCase();
  const missing = [], outside = [], small = [], tiny = [];
  for (const selector of needed) {
    const nodes = Array.from(document.querySelectorAll(selector)).filter(shown);
    if (!nodes.length) missing.push(selector);
    for (const n of nodes) {
      let r = n.getBoundingClientRect();
      // In a help panel that scrolls within itself, what counts is the part shown in it; a
      // control there must be shown whole.
      const scroller = n.closest(".help-content.is-scrolling");
      if (scroller) {
        const v = scroller.getBoundingClientRect();
        const whole = r.top >= v.top - 0.5 && r.bottom <= v.bottom + 0.5;
        if (n.matches("input, button") && !whole) {
          outside.push(name(n) + " not shown whole in its scrolling panel");
          continue;
        }
        r = {left: r.left, right: r.right, top: Math.max(r.top, v.top), bottom: Math.min(r.bottom, v.bottom)};
        if (r.bottom <= r.top) {
          outside.push(name(n) + " scrolled out of its panel");
          continue;
        }
      }
      if (r.left < -0.5 || r.top < -0.5 || r.right > vw + 0.5 || r.bottom > vh + 0.5)
        outside.push(name(n) + " " + [r.left, r.top, r.right, r.bottom].map(Math.round).join(","));
    }
  }
  for (const n of document.querySelectorAll("button, input, a, summary, .ttt-cell")) {
    if (!shown(n) || n.closest(".skip-link")) continue;
    const target = n.classList.contains("box-input") ? n.closest(".box") : n;
    const r = target.getBoundingClientRect();
    if (r.width < 43.5 || r.height < 43.5) small.push(name(n) + " " + Math.round(r.width) + "x" + Math.round(r.height));
  }
  const walker = document.createTreeWalker(document.body, NodeFilter.SHOW_TEXT);
  while (walker.nextNode()) {
    const text = walker.currentNode;
    const parent = text.parentElement;
    if (!text.textContent.trim() || !parent || !shown(parent) || parent.closest(".skip-link, title, svg")) continue;
    // The size as drawn: a grid shrunk with a transform keeps its computed font size.
    const scale = parent.offsetHeight ? parent.getBoundingClientRect().height / parent.offsetHeight : 1;
    const size = parseFloat(getComputedStyle(parent).fontSize) * Math.min(1, scale);
    if (size < 15.95) tiny.push(name(parent) + " " + size.toFixed(1) + "px: " + text.textContent.trim().slice(0, 30));
  }
  return {scrollWidth: document.documentElement.scrollWidth, innerWidth: vw, missing, outside, small, tiny};
}"""  # noqa: E501 (the page script)

#: The on-screen robot's parts, in each gesture it makes (the gesture's end pose: its animations
#: finished), that are outside the viewport or poke out of the robot's picture (over the panels
#: beside it).
ROBOT_POSES = """(gestures) => {
  const robot = document.querySelector(".robot-area .robot");
  const picture = robot.getBoundingClientRect();
  const outside = [];
  const out = (r, box) => r.left < box.left - 0.5 || r.top < box.top - 0.5 || r.right > box.right + 0.5 || r.bottom > box.bottom + 0.5;
  if (out(picture, {left: 0, top: 0, right: window.innerWidth, bottom: window.innerHeight}))
    outside.push("the robot's picture " + [picture.left, picture.top, picture.right, picture.bottom].map(Math.round).join(","));
  for (const gesture of [null, ...gestures]) {
    if (gesture) robot.classList.add("gesture-" + gesture);
    for (const animation of robot.getAnimations({subtree: true}))
      if (animation.effect.getComputedTiming().endTime !== Infinity) animation.finish();
    for (const part of robot.querySelectorAll("g")) {
      const r = part.getBoundingClientRect();
      if (out(r, picture))
        outside.push((gesture || "still") + ": " + part.getAttribute("class") + " " + [r.left, r.top, r.right, r.bottom].map(Math.round).join(","));
    }
    if (gesture) robot.classList.remove("gesture-" + gesture);
  }
  return outside;
}"""  # noqa: E501 (the page script)


def check_every_viewport(page: Page, shoot: Any, screen: str, needed: list[str]) -> list[str]:
    """Measure and photograph ``screen`` at every viewport; the problems found, by viewport."""
    problems = []
    for width, height in VIEWPORTS:
        page.set_viewport_size({"width": width, "height": height})
        page.wait_for_timeout(60)  # one layout and paint
        found = page.evaluate(MEASURE, needed)
        shoot(page, f"{screen}-{width}x{height}")
        where = f"{screen} at {width}x{height}"
        if found["scrollWidth"] > found["innerWidth"]:
            problems.append(
                f"{where}: scrolls sideways ({found['scrollWidth']} > {found['innerWidth']})"
            )
        for kind in ("missing", "outside", "small", "tiny"):
            if found[kind]:
                problems.append(f"{where}: {kind} {found[kind][:6]}")
        robot = page.evaluate(ROBOT_POSES, sorted(GESTURES))
        if robot:
            problems.append(f"{where}: the robot pokes out {robot[:6]}")
    page.set_viewport_size({"width": 1024, "height": 768})
    return problems


def shown_problem(page: Page) -> tuple[int, int]:
    dividend, divisor = (
        int(n) for n in re.findall(r"\d+", page.locator("#expression").inner_text())
    )
    return dividend, divisor


def answer(page: Page, text: str) -> None:
    expect(page.locator("#answer-input")).to_be_enabled(timeout=20_000)
    page.locator("#answer-input").fill(text)
    page.locator("#enter-key").click()


def wrong(page: Page) -> str:
    dividend, divisor = shown_problem(page)
    return str(dividend // divisor + 7)


def right(page: Page) -> str:
    quotient, remainder = divmod(*shown_problem(page))
    return f"{quotient} R {remainder}" if remainder else str(quotient)


def title(page: Page, text: str) -> None:
    expect(page.locator("#help-content .help-title")).to_contain_text(text, timeout=10_000)


def test_every_screen_fits_every_tablet_viewport(
    make_rig, sqlite_db_url: str, thread_server, page: Page, shoot
) -> None:
    rig: Any = make_rig(sqlite_db_url, **FAST_CAPTIONS)
    token = rig.add_student("v01", join_code="VIEWS", difficulty_group="easy")
    tester = rig.add_student("v02", join_code="TESTS", difficulty_group="easy")
    rig.app.state.study.set_tablet_test("v02", "pretest")
    problems: list[str] = []
    with thread_server(rig.app) as server:
        page.goto(f"{server.url}/tablet/{token}")
        page.locator("#start-button").click()
        expect(page.locator("#answer-input")).to_be_enabled(timeout=20_000)
        problems += check_every_viewport(page, shoot, "problem", ANSWERING)

        # Problem 1: think aloud, then a worked example (measured while it is narrated).
        rig.policy.force(HelpAction.THINK_ALOUD, HelpAction.WORKED_EXAMPLE)
        answer(page, wrong(page))
        title(page, "Think out loud")
        problems += check_every_viewport(
            page, shoot, "think-aloud", ANSWERING + HELP_CONTENT["think-aloud"]
        )
        answer(page, wrong(page))
        title(page, "Watch")
        problems += check_every_viewport(
            page, shoot, "worked-example", ANSWERING + HELP_CONTENT["worked-example"]
        )
        answer(page, wrong(page))  # the last try: the answer is shown before the next problem
        title(page, "The answer")
        problems += check_every_viewport(
            page, shoot, "answer-shown", ANSWERING + HELP_CONTENT["worked-example"]
        )

        # Problem 2: a hint on the boxes, then tic-tac-toe.
        rig.policy.force(HelpAction.HINT, HelpAction.BREAK)
        answer(page, wrong(page))
        title(page, "Hint")
        problems += check_every_viewport(page, shoot, "hint", ANSWERING + HELP_CONTENT["hint"])
        answer(page, wrong(page))
        title(page, "Tic-tac-toe")
        expect(page.locator(".ttt-cell:not([disabled])").first).to_be_visible(timeout=10_000)
        problems += check_every_viewport(
            page, shoot, "tic-tac-toe", HELP_CONTENT["tic-tac-toe"] + ["#caption"]
        )
        while not page.locator(".ttt-result").count():
            page.wait_for_function(
                "() => document.querySelector('.ttt-result') || "
                "document.querySelector('.ttt-cell:not([disabled])')",
                timeout=10_000,
            )
            if page.locator(".ttt-result").count():
                break
            page.locator(".ttt-cell:not([disabled])").first.click()
            page.wait_for_timeout(50)
        answer(page, right(page))

        # Problem 3: an interactive tutorial.
        expect(page.locator("#attempt-info")).to_have_text("Try 1 of 3", timeout=10_000)
        rig.policy.force(HelpAction.INTERACTIVE_TUTORIAL)
        answer(page, wrong(page))
        title(page, "solve one together")
        expect(page.locator("#box-input")).to_be_enabled(timeout=10_000)
        problems += check_every_viewport(
            page, shoot, "tutorial", ["#caption", ".key", "#enter-key"] + HELP_CONTENT["tutorial"]
        )

        # The pretest on another tablet: one "next box" and one "next question".
        page.goto(f"{server.url}/tablet/{tester}")
        page.locator("#start-button").click()
        expect(page.locator("#test-box-q0")).to_be_focused(timeout=15_000)
        assert page.locator("#enter-key").inner_text() == "Next box"
        assert page.locator("#test-next").inner_text() == "Next question"
        assert page.get_by_role("button", name=re.compile("^Next")).count() == 2
        problems += check_every_viewport(page, shoot, "test", TESTING)
        page.goto("about:blank")  # the tablet's socket closes before the server stops
    assert problems == [], "\n".join(problems)


def answer_right_until_level_5(page: Page) -> None:
    """The hard group meets levels 3, 4, 5: answer the first two problems right."""
    for _ in range(2):
        before = page.locator("#expression").inner_text()
        answer(page, right(page))
        expect(page.locator("#expression")).not_to_have_text(before, timeout=20_000)
    expect(page.locator("#answer-input")).to_be_enabled(timeout=20_000)


def test_the_hard_groups_largest_layouts_fit_every_tablet_viewport(
    make_rig, sqlite_db_url: str, thread_server, page: Page, shoot
) -> None:
    rig: Any = make_rig(sqlite_db_url, **FAST_CAPTIONS)
    helped = rig.add_student("h01", difficulty_group="hard")
    tutored = rig.add_student("h02", difficulty_group="hard")
    problems: list[str] = []
    with thread_server(rig.app) as server:
        page.goto(f"{server.url}/tablet/{helped}")
        page.locator("#start-button").click()
        expect(page.locator("#answer-input")).to_be_enabled(timeout=20_000)
        answer_right_until_level_5(page)
        assert len(str(shown_problem(page)[0])) >= 3  # a level-5 problem
        problems += check_every_viewport(page, shoot, "hard-problem", ANSWERING)

        rig.policy.force(HelpAction.WORKED_EXAMPLE, HelpAction.HINT)
        answer(page, wrong(page))
        title(page, "Watch")
        problems += check_every_viewport(
            page, shoot, "hard-worked-example", ANSWERING + HELP_CONTENT["worked-example"]
        )
        answer(page, wrong(page))
        title(page, "Hint")
        problems += check_every_viewport(page, shoot, "hard-hint", ANSWERING + HELP_CONTENT["hint"])
        answer(page, wrong(page))
        title(page, "The answer")
        problems += check_every_viewport(
            page, shoot, "hard-answer-shown", ANSWERING + HELP_CONTENT["worked-example"]
        )

        page.goto(f"{server.url}/tablet/{tutored}")
        page.locator("#start-button").click()
        expect(page.locator("#answer-input")).to_be_enabled(timeout=20_000)
        answer_right_until_level_5(page)
        rig.policy.force(HelpAction.INTERACTIVE_TUTORIAL)
        answer(page, wrong(page))
        title(page, "solve one together")
        expect(page.locator("#box-input")).to_be_enabled(timeout=10_000)
        tutoring = ["#caption", ".key", "#enter-key"] + HELP_CONTENT["tutorial"]
        problems += check_every_viewport(page, shoot, "hard-tutorial", tutoring)
        # Far down the example's boxes, on the 7" tablet the grid scrolls inside its panel to
        # keep the box being filled in view.
        page.set_viewport_size({"width": 600, "height": 960})
        example = re.findall(r"\d+", page.locator("#help-content .help-title").inner_text())
        layout = long_division_layout(int(example[0]), int(example[1])).to_dict()
        values = {box["id"]: str(box["value"]) for box in layout["boxes"]}
        lowest = max(layout["boxes"], key=lambda box: box["row"])["id"]
        while (current := page.locator(".box--current").get_attribute("data-box")) != lowest:
            expect(page.locator("#box-input")).to_be_enabled(timeout=10_000)
            page.locator("#box-input").fill(values[str(current)])
            page.locator("#enter-key").click()
            expect(page.locator(".box--current")).not_to_have_attribute(
                "data-box", str(current), timeout=10_000
            )
        expect(page.locator("#box-input")).to_be_enabled(timeout=10_000)
        assert page.evaluate("document.querySelector('#help-content').scrollTop") > 0
        problems += check_every_viewport(page, shoot, "hard-tutorial-lower-box", tutoring)
        page.goto("about:blank")
    assert problems == [], "\n".join(problems)
