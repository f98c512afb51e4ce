/**
 * What the scene tells the page about itself, as data attributes on its host, so that
 * end-to-end tests and the benchmark can assert what is drawn without reading WebGL state:
 *
 *   data-scene-ready      "true" once a frame has been drawn
 *   data-scene-frames     frames drawn so far (render on demand: it stays put when idle)
 *   data-preview-time     preview: playback time drawn (s, 3 decimals); -duration, -playing
 *   data-mirror-x/-y      the carriage position drawn (mm, 2 decimals), every mode
 *   data-mirror-live      "true" once a live status report has been drawn
 *   data-mirror-gliding   "true" while the live mirror still glides towards the newest
 *                         report (more frames follow); "false" once it has drawn that report
 *   data-scene-geometries / -textures / -programs   the renderer's counts (renderer.info)
 *
 * Depths (mm in front of the table's plane) at which the overlays are drawn, too.
 */
import type { WebGLInfo } from "three";
import type { Pose } from "./pose";

export const OVERLAY = { travel: 0, limit: 1, trail: 3, arrows: 6 } as const;

/** Every data attribute the scene writes on its host (removed again by dispose). */
export const PUBLISHED = [
  "sceneMode",
  "sceneReady",
  "sceneFrames",
  "mirrorX",
  "mirrorY",
  "mirrorLive",
  "mirrorGliding",
  "previewTime",
  "previewDuration",
  "previewPlaying",
  "sceneGeometries",
  "sceneTextures",
  "scenePrograms",
] as const;

export interface FrameFacts {
  frames: number;
  pose: Pose;
  preview: { time: number; duration: number; playing: boolean } | null;
  info: WebGLInfo;
  hasLive: boolean;
  /** Live mirror: the drawn pose still moves, another frame follows. */
  gliding: boolean;
}

export function publishFrame(host: HTMLElement, facts: FrameFacts): void {
  const d = host.dataset;
  d.sceneReady = "true";
  d.sceneFrames = String(facts.frames);
  set(d, "mirrorX", facts.pose.x.toFixed(2));
  set(d, "mirrorY", facts.pose.y.toFixed(2));
  set(d, "mirrorLive", String(facts.hasLive));
  set(d, "mirrorGliding", String(facts.gliding));
  if (facts.preview) {
    set(d, "previewTime", facts.preview.time.toFixed(3));
    set(d, "previewDuration", facts.preview.duration.toFixed(3));
    set(d, "previewPlaying", String(facts.preview.playing));
  } else {
    delete d.previewTime;
    delete d.previewDuration;
    delete d.previewPlaying;
  }
  set(d, "sceneGeometries", String(facts.info.memory.geometries));
  set(d, "sceneTextures", String(facts.info.memory.textures));
  set(d, "scenePrograms", String(facts.info.programs?.length ?? 0));
}

/** Write only changed values: a MutationObserver then sees real changes only. */
function set(d: DOMStringMap, key: string, value: string): void {
  if (d[key] !== value) d[key] = value;
}
