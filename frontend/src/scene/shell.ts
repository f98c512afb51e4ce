/**
 * The scene shell: one object owns the renderer, the camera, the machine model, the overlays
 * and the render loop of one view (three.js manual and editor practice).
 *
 * - Renders on demand: a frame is drawn only when something changed (props, size, camera),
 *   and frames keep coming only while the preview plays or the live mirror glides towards a
 *   report. An idle view costs nothing.
 * - The canvas is sized by CSS (it fills the host); a ResizeObserver gives the renderer the
 *   host's size with `setSize(w, h, false)`, so three.js never writes the canvas's style.
 * - `dispose()` frees every geometry, material and texture, the renderer and its WebGL
 *   context, and removes from the host all it added.
 * - Time comes from `deps.now` and frames from `deps.requestFrame`: tests inject both.
 */
import {
  Color,
  DirectionalLight,
  HemisphereLight,
  PerspectiveCamera,
  Scene,
  type Object3D,
  type WebGLRenderer,
} from "three";
import { OrbitControls } from "three/examples/jsm/controls/OrbitControls.js";
import type {
  Box,
  LiveFrame,
  SceneHandle,
  SceneInit,
  SceneProps,
  TrajectorySample,
} from "../scene-api";
import { sameBox, sameDirection, validBox } from "./box";
import { PlayerControls } from "./controls";
import { disposeTree } from "./dispose";
import { LiveFollower } from "./live";
import { buildModel, type MachineModel } from "./models";
import { OVERLAY, PUBLISHED, publishFrame } from "./observe";
import { boxOverlay, JogArrows, Trail } from "./overlays";
import { PlaybackClock } from "./player";
import { NEUTRAL, poseOfFrame, samePose, type Pose } from "./pose";
import { poseAt, sampleIndexAt, trajectoryDuration } from "./samples";

export interface SceneDeps {
  /** Monotonic time, seconds. */
  now(): number;
  requestFrame(callback: () => void): number;
  cancelFrame(id: number): void;
}

export const browserDeps: SceneDeps = {
  now: () => performance.now() / 1000,
  requestFrame: (callback) => requestAnimationFrame(callback),
  cancelFrame: (id) => cancelAnimationFrame(id),
};

/**
 * On a software renderer (no GPU) every frame is rasterised on the CPU and then copied to the
 * page while the page's main thread waits; on a busy machine one frame blocked the page for up
 * to 0.85 s, long enough for the control lease's heartbeats (every 250 ms, lapse after 0.75 s)
 * to miss and a running session to end "interrupted". There the scene draws a quarter of the
 * pixels (the browser scales the canvas up) and at most SOFTWARE_FPS frames a second.
 */
export const SOFTWARE_PIXEL_RATIO = 0.5;
export const SOFTWARE_FPS = 20;

export interface SceneOptions {
  /** The context is a software renderer (see index.ts). */
  software: boolean;
}

/** How often (s) a playing preview reports its time to the view (it re-renders on it). */
const TIME_REPORT_S = 0.2;
const BACKGROUND = 0xe9eef4;

export class MachineScene implements SceneHandle {
  private readonly scene = new Scene();
  private readonly camera = new PerspectiveCamera(35, 16 / 10, 10, 20000);
  private readonly orbit: OrbitControls;
  private readonly resize: ResizeObserver;
  private readonly clock: PlaybackClock;
  private readonly follower = new LiveFollower();
  private props: SceneProps;
  private model: MachineModel | null = null;
  private modelKey = "";
  private readonly overlays: Record<"travel" | "limit", Object3D | null> = {
    travel: null,
    limit: null,
  };
  private trail: Trail | null = null;
  private arrows: JogArrows | null = null;
  private direction: { dx: number; dy: number } | null = null;
  private player: PlayerControls | null = null;
  private lastFrame: LiveFrame | null = null;
  private livePose: Pose | null = null;
  private frameId = 0;
  private frames = 0;
  private drawnAt = Number.NEGATIVE_INFINITY;
  private reportedAt = Number.NEGATIVE_INFINITY;
  private reported = "";
  private disposed = false;

  constructor(
    private readonly host: HTMLElement,
    private readonly init: SceneInit,
    private readonly renderer: WebGLRenderer,
    private readonly deps: SceneDeps = browserDeps,
    private readonly options: SceneOptions = { software: false },
  ) {
    this.props = {
      mode: init.mode,
      machine: init.machine,
      trajectory: init.trajectory ?? null,
      live: init.live ?? null,
      limitBox: init.limitBox ?? null,
      jogDirection: init.jogDirection ?? null,
    };
    this.clock = new PlaybackClock(deps.now);
    this.clock.play(); // a preview plays as soon as it has a trajectory

    renderer.setClearColor(new Color(BACKGROUND), 1);
    renderer.setPixelRatio(
      options.software ? SOFTWARE_PIXEL_RATIO : Math.min(window.devicePixelRatio || 1, 2),
    );
    const canvas = renderer.domElement;
    canvas.classList.add("scene-canvas");
    host.append(canvas);

    this.scene.add(new HemisphereLight(0xffffff, 0x8a97a6, 2.2));
    const sun = new DirectionalLight(0xffffff, 2.2);
    sun.position.set(700, 1400, 1200);
    this.scene.add(sun);

    this.orbit = new OrbitControls(this.camera, canvas);
    this.orbit.minDistance = 300;
    this.orbit.maxDistance = 5000;
    this.orbit.addEventListener("change", this.invalidate);

    this.resize = new ResizeObserver(() => this.fit());
    this.resize.observe(host);

    this.apply(this.props, true);
    this.fit();
  }

  update(changes: Partial<SceneProps>): void {
    if (this.disposed) return;
    const next = { ...this.props, ...changes };
    this.apply(next, false);
  }

  dispose(): void {
    if (this.disposed) return;
    this.disposed = true;
    if (this.frameId) this.deps.cancelFrame(this.frameId);
    this.frameId = 0;
    this.resize.disconnect();
    this.orbit.removeEventListener("change", this.invalidate);
    this.orbit.dispose();
    this.player?.dispose();
    this.trail?.dispose();
    this.arrows?.dispose();
    for (const key of ["travel", "limit"] as const) {
      const overlay = this.overlays[key];
      if (overlay) disposeTree(overlay);
    }
    if (this.model) disposeTree(this.model.root);
    disposeTree(this.scene);
    this.renderer.dispose();
    // Release the WebGL context now, not at garbage collection: browsers keep only a few
    // (Chromium 16) and drop the oldest with a warning when a view is opened many times.
    this.renderer.forceContextLoss();
    this.renderer.domElement.remove();
    for (const name of PUBLISHED) delete this.host.dataset[name];
  }

  /** Ask for one frame (no-op if one is already coming). */
  private readonly invalidate = (): void => {
    if (this.disposed || this.frameId) return;
    this.frameId = this.deps.requestFrame(this.frame);
  };

  /** Take new props; draw a frame only if the picture changes (reports of an idle machine
   * arrive several times a second and change nothing). */
  private apply(next: SceneProps, first: boolean): void {
    const before = this.props;
    this.props = next;
    let dirty = first;
    const machineKey = keyOf(next.machine);
    const rebuilt = first || machineKey !== this.modelKey;
    if (rebuilt) this.rebuildModel(machineKey);
    if (first || next.trajectory !== before.trajectory) {
      this.setTrajectory(next.trajectory);
      dirty = true;
    }
    if (rebuilt || !sameBox(next.limitBox, before.limitBox)) {
      this.setLimitBox(next.limitBox);
      dirty = true;
    }
    if (first || next.mode !== before.mode) {
      this.setMode();
      dirty = true;
    }
    if (next.live && next.live !== this.lastFrame) dirty = this.receive(next.live) || dirty;
    const direction = next.mode === "jog" ? (next.jogDirection ?? null) : null;
    if (rebuilt || !sameDirection(direction, this.direction)) {
      this.direction = direction;
      this.arrows?.setDirection(direction);
      dirty = true;
    }
    if (dirty || rebuilt) this.invalidate();
  }

  private rebuildModel(key: string): void {
    if (this.model) disposeTree(this.model.root);
    if (this.overlays.travel) disposeTree(this.overlays.travel);
    const { kind, profile, side } = this.props.machine;
    const model = buildModel(kind, profile, side);
    this.model = model;
    this.modelKey = key;
    this.scene.add(model.root);
    const travel = validBox({
      x_min: profile.travel_x.min,
      x_max: profile.travel_x.max,
      y_min: profile.travel_y.min,
      y_max: profile.travel_y.max,
    });
    this.overlays.travel = travel
      ? boxOverlay(travel, model.planeZ + OVERLAY.travel, "travel")
      : null;
    if (this.overlays.travel) this.scene.add(this.overlays.travel);
    this.camera.position.copy(model.eye);
    this.orbit.target.copy(model.focus);
    this.orbit.update();
    // A new machine starts from its own reports.
    this.follower.reset();
    this.lastFrame = null;
    this.livePose = null;
    if (this.trail) this.setTrajectory(this.props.trajectory);
    if (this.arrows) this.setMode();
    this.arrows?.setDirection(this.direction);
  }

  private setTrajectory(trajectory: TrajectorySample[] | null | undefined): void {
    this.trail?.dispose();
    this.trail = null;
    const samples = trajectory ?? [];
    this.clock.setDuration(trajectoryDuration(samples));
    if (samples.length > 1 && this.model) {
      this.trail = new Trail(samples, this.model.planeZ + OVERLAY.trail);
      this.trail.root.visible = this.props.mode === "preview";
      this.scene.add(this.trail.root);
    }
  }

  private setLimitBox(limit: Box | null | undefined): void {
    if (this.overlays.limit) disposeTree(this.overlays.limit);
    this.overlays.limit = null;
    const box = validBox(limit);
    if (box && this.model) {
      this.overlays.limit = boxOverlay(box, this.model.planeZ + OVERLAY.limit, "limit");
      this.scene.add(this.overlays.limit);
    }
  }

  private setMode(): void {
    const mode = this.props.mode;
    this.host.dataset.sceneMode = mode;
    if (mode === "preview" && !this.player) {
      this.player = new PlayerControls(this.init.messages, this.init.locale, {
        toggle: () => {
          this.clock.toggle();
          this.invalidate();
        },
        seek: (t) => {
          this.clock.seek(t);
          this.invalidate();
        },
        speed: (factor) => {
          this.clock.setSpeed(factor);
          this.invalidate();
        },
      });
      this.host.append(this.player.element);
    } else if (mode !== "preview" && this.player) {
      this.player.dispose();
      this.player = null;
    }
    if (mode === "jog" && !this.arrows && this.model) {
      this.arrows = new JogArrows(this.model.planeZ + OVERLAY.arrows);
      this.scene.add(this.arrows.root);
    } else if (mode !== "jog" && this.arrows) {
      this.arrows.dispose();
      this.arrows = null;
    }
    if (this.trail) this.trail.root.visible = mode === "preview";
  }

  /** A status report; true if the mirror has to move (or show its first pose). */
  private receive(frame: LiveFrame): boolean {
    const first = this.lastFrame === null;
    this.lastFrame = frame;
    const pose = poseOfFrame(frame, this.livePose);
    const previous = this.follower.target;
    this.livePose = pose;
    const now = this.deps.now();
    const moving = this.follower.moving(now);
    this.follower.push(pose, frame.at, now);
    return first || moving || previous === null || !samePose(previous, pose);
  }

  private fit(): void {
    const width = this.host.clientWidth;
    const height = this.host.clientHeight;
    if (width <= 0 || height <= 0) return;
    this.renderer.setSize(width, height, false);
    this.camera.aspect = width / height;
    this.camera.updateProjectionMatrix();
    this.invalidate();
  }

  private readonly frame = (): void => {
    this.frameId = 0;
    if (this.disposed || !this.model) return;
    const now = this.deps.now();
    if (this.options.software && now - this.drawnAt < 1 / SOFTWARE_FPS) {
      this.invalidate(); // too soon on a software renderer: draw at a later frame
      return;
    }
    this.drawnAt = now;
    const { mode } = this.props;
    let pose: Pose = NEUTRAL;
    let animating: boolean;
    let preview: { time: number; duration: number; playing: boolean } | null = null;
    if (mode === "preview") {
      const samples = this.props.trajectory ?? [];
      const time = this.clock.time();
      const playing = this.clock.playing && samples.length > 0;
      if (samples.length > 0) {
        pose = poseAt(samples, time);
        this.trail?.setPlayed(sampleIndexAt(samples, time));
      }
      animating = playing;
      preview = { time, duration: this.clock.duration, playing };
      this.player?.render({
        time,
        duration: this.clock.duration,
        playing,
        speed: this.clock.speed,
        enabled: samples.length > 0,
      });
    } else {
      pose = this.follower.sample(now) ?? NEUTRAL;
      animating = this.follower.moving(now);
    }
    this.model.setPose(pose);
    this.arrows?.setAt(pose.x, pose.y);
    this.renderer.render(this.scene, this.camera);
    this.frames += 1;
    publishFrame(this.host, {
      frames: this.frames,
      pose,
      preview,
      info: this.renderer.info,
      hasLive: this.lastFrame !== null,
      gliding: !preview && animating,
    });
    if (preview) this.reportTime(preview, now);
    if (animating) this.invalidate();
  };

  /** Tell the view the preview's time: at most every TIME_REPORT_S while playing. */
  private reportTime(p: { time: number; duration: number; playing: boolean }, now: number): void {
    const key = `${p.time.toFixed(2)}/${p.duration}/${p.playing}`;
    if (key === this.reported) return;
    if (p.playing && now - this.reportedAt < TIME_REPORT_S) return;
    this.reported = key;
    this.reportedAt = now;
    this.init.onPreviewTime?.(p.time, p.duration);
  }
}

/** What makes a different model: kind, side and the profile's content (not its identity). */
function keyOf(machine: SceneProps["machine"]): string {
  return JSON.stringify([machine.kind, machine.side, machine.profile]);
}
