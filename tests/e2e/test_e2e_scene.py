"""The 3D scene in real headless Chromium (WebGL 2 on its software renderer), in the views
that show it, against the real backend and the simulator on a pty:

- preview (routine editor): the planner's trajectory plays (time advances), pauses, scrubs and
  changes speed; the canvas is not blank (its pixels, read from a screenshot) and shows the
  machine in a different pose at a different time;
- jog mode (machine console): the mirror follows the simulated machine to where it stopped,
  the arrows show while a jog button is held, and an idle view draws no frames;
- leaving and re-entering the view 20 times frees every WebGL buffer, texture, program and
  context (counted in the page) and the renderer's own counts do not grow;
- without WebGL the view says so, in the user's language, and nothing breaks.

The scene publishes what it drew as data attributes on its host (src/scene/observe.ts).
"""

from __future__ import annotations

import re
import time
from typing import Any

from pixels import decode_png
from playwright.sync_api import expect

HOST = ".scene-host"
BACKGROUND = (0xE9, 0xEE, 0xF4)  # the scene's clear colour

# Counts the WebGL objects the page creates and deletes, and the contexts it creates and
# loses, before any page script runs (so three.js's own calls are counted).
GL_COUNTER = """
(() => {
  const counts = { live: {}, contexts: 0, lost: 0 };
  window.__gl = counts;
  const kinds = ["Buffer", "Texture", "Program", "Framebuffer", "Renderbuffer", "VertexArray"];
  for (const Ctx of [WebGL2RenderingContext.prototype]) {
    for (const kind of kinds) {
      const create = Ctx["create" + kind];
      const remove = Ctx["delete" + kind];
      counts.live[kind] = 0;
      Ctx["create" + kind] = function (...args) {
        const made = create.apply(this, args);
        if (made) counts.live[kind] += 1;
        return made;
      };
      Ctx["delete" + kind] = function (object, ...rest) {
        if (object) counts.live[kind] -= 1;
        return remove.call(this, object, ...rest);
      };
    }
  }
  const getContext = HTMLCanvasElement.prototype.getContext;
  HTMLCanvasElement.prototype.getContext = function (type, ...rest) {
    const context = getContext.call(this, type, ...rest);
    if (context && type === "webgl2" && !this.__counted) {
      this.__counted = true;
      counts.contexts += 1;
      this.addEventListener("webglcontextlost", () => (counts.lost += 1));
    }
    return context;
  };
})();
"""

NO_WEBGL = """
(() => {
  const getContext = HTMLCanvasElement.prototype.getContext;
  HTMLCanvasElement.prototype.getContext = function (type, ...rest) {
    if (/webgl/.test(type)) return null;
    return getContext.call(this, type, ...rest);
  };
})();
"""


def wait_until(predicate: Any, timeout: float, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"{what} not met in time"
        time.sleep(0.05)


def host_data(page: Any) -> dict[str, str]:
    return page.eval_on_selector(HOST, "el => ({...el.dataset})")


def canvas_image(page: Any) -> Any:
    return decode_png(page.locator(f"{HOST} canvas").screenshot())


def test_preview_plays_the_planned_trajectory_and_draws_the_machine(
    new_page, sign_in, make_user, make_patient, pty_machine, shot
) -> None:
    pty_machine("Tobillo escena")
    therapist = make_user("therapist")
    patient_id = make_patient(therapist, name="Ana Torres")
    page = new_page()
    sign_in(page, therapist, path=f"/patients/{patient_id}/routines/new")
    host = page.locator(HOST)
    expect(host).to_have_attribute("data-scene-ready", "true", timeout=30_000)
    expect(host).to_have_attribute("data-scene-mode", "preview")
    # The planner's trajectory arrives and plays by itself.
    expect(host).to_have_attribute("data-preview-duration", re.compile(r"^[1-9]\d*\.\d{3}$"))
    first = float(host_data(page)["previewTime"])
    wait_until(lambda: float(host_data(page)["previewTime"]) > first + 0.3, 10, "time advances")
    expect(page.get_by_test_id("preview-time")).to_be_visible()  # the view hears it too

    # Pause: the time stays; the scene stops drawing (render on demand).
    play = page.get_by_test_id("preview-play")
    play.click()
    expect(host).to_have_attribute("data-preview-playing", "false")
    paused = host_data(page)
    time.sleep(0.5)
    again = host_data(page)
    assert again["previewTime"] == paused["previewTime"]
    assert again["sceneFrames"] == paused["sceneFrames"], "an idle scene kept rendering"

    # Scrub to two times: different poses, both clearly drawn.
    duration = float(paused["previewDuration"])
    scrub = page.get_by_test_id("preview-scrub")
    scrub.fill("0")
    expect(host).to_have_attribute("data-preview-time", "0.000")
    at_start = canvas_image(page)
    quarter = round(duration / 4, 2)
    scrub.fill(str(quarter))
    expect(host).to_have_attribute("data-preview-time", f"{quarter:.3f}")
    assert host_data(page)["mirrorY"] != "0.00", "the carriage did not move along the path"
    at_quarter = canvas_image(page)
    assert at_start.share_unlike(BACKGROUND) > 0.08, "the canvas is (nearly) blank"
    assert len(at_start.colours()) > 200, "the canvas has too few colours to be the machine"
    assert at_start.difference(at_quarter) > 0.002, "the machine looks the same at both times"
    shot(page, "scene-preview")

    # Faster: 16x covers far more trajectory time per second than 1x did.
    page.get_by_test_id("preview-speed").select_option("16")
    scrub.fill("0")
    play.click()
    expect(host).to_have_attribute("data-preview-playing", "true")
    start = time.monotonic()
    wait_until(
        lambda: float(host_data(page)["previewTime"]) >= min(duration, 4.0),
        10,
        "16x playback",
    )
    assert time.monotonic() - start < 3.0, "16x is not faster than real time"
    assert page.problems == [], page.problems


def test_jog_view_mirrors_the_machine_and_shows_the_direction(
    new_page, sign_in, make_user, pty_machine, shot
) -> None:
    sim, machine_id = pty_machine("Tobillo espejo", time_factor=4.0)
    therapist = make_user("therapist")
    page = new_page()
    sign_in(page, therapist, path=f"/machines/{machine_id}")
    host = page.locator(HOST)
    expect(host).to_have_attribute("data-scene-mode", "jog", timeout=30_000)
    expect(host).to_have_attribute("data-mirror-live", "true")
    expect(host).to_have_attribute("data-mirror-y", "0.00")
    page.get_by_role("button", name="Take control").first.click()
    expect(page.get_by_text("You control this machine.")).to_be_visible()

    button = page.get_by_test_id("jog-y+")
    button.scroll_into_view_if_needed()
    box = button.bounding_box()
    assert box is not None
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.mouse.down()
    try:
        wait_until(lambda: sim.position[1] > 8.0, 15, "the jog moves the machine")
        # The mirror follows while it moves (a report or two behind, never ahead).
        wait_until(lambda: float(host_data(page)["mirrorY"]) > 4.0, 5, "the mirror follows")
        assert float(host_data(page)["mirrorY"]) <= sim.position[1] + 0.05
        shot(page, "scene-jog-moving")
    finally:
        page.mouse.up()
    expect(page.get_by_test_id("machine-state")).to_have_text("Idle")
    stopped = sim.position[1]

    # The mirror glides to the last report over up to half a second: being within 0.03 mm of
    # it does not mean the glide is over, so wait for the frame that ends it.
    def settled_at_the_stop(data: dict[str, str]) -> bool:
        return abs(float(data["mirrorY"]) - stopped) < 0.03 and data["mirrorGliding"] == "false"

    wait_until(
        lambda: settled_at_the_stop(host_data(page)),
        5,
        "the mirror ends where the machine stopped",
    )
    # Idle: status reports keep coming, but the same pose draws no new frame.
    frames = host_data(page)["sceneFrames"]
    time.sleep(1.0)
    assert host_data(page)["sceneFrames"] == frames, "an idle mirror kept rendering"
    assert page.problems == [], page.problems


def test_twenty_visits_of_the_view_free_every_webgl_resource(
    new_page, sign_in, make_user, pty_machine
) -> None:
    _, machine_id = pty_machine("Tobillo memoria")
    therapist = make_user("therapist")
    page = new_page()
    page.add_init_script(GL_COUNTER)
    sign_in(page, therapist, path="/today")
    page.goto("/today")  # counted from a fresh page
    host = page.locator(HOST)

    def visit() -> dict[str, str]:
        # In-app navigation: the router swaps views without reloading the page.
        page.evaluate(
            "path => { history.pushState(null, '', path);"
            " dispatchEvent(new PopStateEvent('popstate')); }",
            f"/machines/{machine_id}",
        )
        expect(host).to_have_attribute("data-scene-ready", "true", timeout=30_000)
        expect(host).to_have_attribute("data-mirror-live", "true")
        data = host_data(page)
        page.go_back()
        expect(host).to_have_count(0)
        return data

    first = visit()
    gl_after_first = page.evaluate("() => JSON.parse(JSON.stringify(window.__gl))")
    last = first
    for _ in range(19):
        last = visit()
    gl = page.evaluate("() => JSON.parse(JSON.stringify(window.__gl))")
    # The renderer of the 20th visit holds what the first held: nothing accumulates.
    for key in ("sceneGeometries", "sceneTextures", "scenePrograms"):
        assert last[key] == first[key], (key, first[key], last[key])
    # Every buffer, program and vertex array made by 20 visits (geometries, materials) was
    # deleted when its view was left ...
    for kind in ("Buffer", "Program", "VertexArray", "Renderbuffer"):
        assert gl["live"][kind] == 0, gl
    # ... what stays are the few objects each three.js renderer makes once at start and
    # never deletes (4 empty textures in WebGLState, 3 scratch framebuffers): the same
    # number per visit, whatever the scene held, and gone with the context below.
    fixed = {"Texture": 4, "Framebuffer": 3}
    assert {k: gl_after_first["live"][k] for k in fixed} == fixed, gl_after_first
    assert {k: gl["live"][k] for k in fixed} == {k: 20 * n for k, n in fixed.items()}, gl
    # ... and every context was released at once, not left for the garbage collector.
    assert gl["contexts"] == 20, gl
    assert gl["lost"] == 20, gl
    assert page.problems == [], page.problems


def test_without_webgl_the_view_says_so_in_the_users_language(
    new_page, sign_in, make_user, pty_machine, shot
) -> None:
    _, machine_id = pty_machine("Tobillo sin WebGL")
    therapist = make_user("therapist")
    for locale, text in (
        ("en-US", "This browser cannot show the 3D view (WebGL is unavailable)."),
        ("es-MX", "WebGL"),
    ):
        page = new_page(locale=locale)
        page.add_init_script(NO_WEBGL)
        sign_in(page, therapist, path=f"/machines/{machine_id}")
        note = page.locator(".scene-error")
        expect(note).to_contain_text(text, timeout=30_000)
        expect(page.locator(f"{HOST} canvas")).to_have_count(0)
        # The rest of the console still works: the readout shows the machine.
        expect(page.get_by_test_id("machine-state")).to_have_text(re.compile(r"\w"))
        if locale == "es-MX":
            assert "browser" not in note.inner_text()
            shot(page, "scene-no-webgl-es")
        assert page.problems == [], page.problems
