/**
 * kirikomi_highlight.js — the KIRIKOMI_hair_highlight glTF extension at run time, for three.js (WebGL2).
 *
 * The 2013 thesis's kirikomi (cut-in) hair highlight: a band evaluated on a proxy sphere placed like the
 * head and shown only on the hair through a UV mask. This module is the second implementation of the band
 * (the first is kirikomi_assets/highlight.py with the reference renderer in kirikomi_assets/render/); a
 * browser test keeps the two within IoU 0.97 and 2/255 on band pixels. It is what an engine integrator
 * ports: read the extension, compute the per-view terms once per frame on the CPU, evaluate the band per
 * pixel in the hair's fragment shader.
 *
 *   import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
 *   import { KirikomiHighlightPlugin } from './kirikomi_highlight.js';
 *   const loader = new GLTFLoader();
 *   loader.register((parser) => new KirikomiHighlightPlugin(parser));
 *   const gltf = await loader.loadAsync('character_kirikomi.glb');
 *   const band = gltf.userData.kirikomi;          // a KirikomiHighlight, or undefined without the extension
 *   band.patchMaterials();                         // the hair's own materials get the band on top
 *   // every frame, after the camera moved:        band.update(camera, renderer); renderer.render(scene, camera);
 *
 * Symbols (thesis; see ../shared/METHOD.md): A head up, B head forward, G = A x B, Y world up, O camera
 * position, P sphere centre, C camera up, H camera forward, N the sphere normal seen through a pixel;
 * e width, h offset, i/j upper/lower limit, n cut, r profile_length.
 *
 * What matches the reference renderer, and how:
 *  - per-view terms (eqs 2.2-2.9, width_mode, cut_side, K^.B blended below |K| = 0.01): viewTerms(), in
 *    float64 on the CPU, exactly as highlight.view_terms;
 *  - per pixel: the ray through the pixel centre (row 0 at the top, as the CPU's camera rays), its hit on
 *    the sphere by the stable form of Haines et al. (render/buffers.py intersect_sphere) in sphere-centred,
 *    radius-scaled coordinates;
 *  - the analytic edge: box-filtered slab coverage with w = |dx/dx| + |dx/dy| where each derivative is the
 *    larger one-sided finite difference of x = A.N - f to the neighbouring pixel centres that see the sphere
 *    (render/effects.py fwidth + slab_coverage). The neighbours' rays are intersected in the shader, which is
 *    exact where the GPU's fwidth (one 2x2 quad's difference) would not be;
 *  - the mask: nearest texel, repeat wrap (texelFetch), multiplied into the coverage;
 *  - colour: composited in linear light, c + (band - c) * opacity * coverage, then sRGB encoded.
 */
import * as THREE from 'three';

export const EXTENSION = 'KIRIKOMI_hair_highlight';
/** Below this |K| (eq. 2.8) K^.B is blended towards 0: highlight.KB_DEGENERATE_DELTA. */
export const KB_DEGENERATE_DELTA = 1e-2;
/** The reference renderer's background, linear RGB (render/renderer.py BACKGROUND). */
export const BACKGROUND = [0.78, 0.80, 0.84];

// ------------------------------------------------------------------------------------------------
// float64 vector helpers on plain [x, y, z] arrays
// ------------------------------------------------------------------------------------------------
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const scale = (a, s) => [a[0] * s, a[1] * s, a[2] * s];
const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const norm = (a) => Math.sqrt(dot(a, a));
const unit = (a) => scale(a, 1 / norm(a));

/** sRGB encoding of one linear value, clipped to [0, 1] first (render/images.py linear_to_srgb). */
export function linearToSrgb(c) {
  c = Math.min(Math.max(c, 0), 1);
  return c <= 0.0031308 ? c * 12.92 : 1.055 * Math.pow(c, 1 / 2.4) - 0.055;
}

/** The head frame made orthonormal as setup.HeadFrame does: A kept, B loses its component along A. */
export function headFrame(up, forward) {
  const a = unit(up);
  const b = sub(forward, scale(a, dot(forward, a)));
  return { up: a, forward: unit(b) };
}

/**
 * Eqs (2.2)-(2.9) for one view: highlight.view_terms, term by term.
 * All vectors are [x, y, z] in world space: A head up (unit), B head forward (unit, orthogonal to A),
 * Y world up (unit), O camera position, P head (sphere) position, C camera up, H camera forward.
 * Returns { f, F, m, k, kb } with F the (unnormalised) cut direction, negated for cut_side 'left'.
 */
export function viewTerms(params, A, B, Y, O, P, C, H) {
  const c2 = dot(C, C);
  if (c2 === 0) throw new Error('camera up vector C is zero: eq. (2.3) divides by |C|^2');
  const eyeToHead = sub(P, O);
  const dist = norm(eyeToHead);
  if (dist === 0) throw new Error('camera position O equals the head position P');
  const D = scale(C, dot(B, C) / c2); // (2.3)
  const k = dot(D, Y); // (2.4)
  const f = Math.max(Math.min(params.offset + k, params.upper_limit), params.lower_limit); // (2.2)
  const E = scale(eyeToHead, 1 / dist);
  let F = cross(E, A); // (2.6), unnormalised as printed
  if (params.cut_side === 'left') F = scale(F, -1);
  const G = cross(A, B);
  const K = add(scale(B, dot(H, B) / dot(B, B)), scale(G, dot(H, G) / dot(G, G))); // (2.8)
  const kb = dot(K, B) / Math.max(norm(K), KB_DEGENERATE_DELTA);
  const m = params.width_mode === 'paper'
    ? Math.min(kb + 1, 1 - params.profile_length) // (2.9) as printed
    : Math.min(1 - Math.abs(kb), 1 - params.profile_length); // back view as long as the front
  return { f, F, m, k, kb };
}

/** Camera position O, up C, forward H, right, as [x, y, z] world vectors, from a three.js camera. */
export function cameraVectors(camera) {
  camera.updateMatrixWorld();
  const e = camera.matrixWorld.elements;
  const right = unit([e[0], e[1], e[2]]);
  const up = unit([e[4], e[5], e[6]]);
  const forward = unit([-e[8], -e[9], -e[10]]);
  return { eye: [e[12], e[13], e[14]], right, up, forward };
}

// ------------------------------------------------------------------------------------------------
// GLSL: the band, shared by the preview material and by patched materials
// ------------------------------------------------------------------------------------------------
export const BAND_UNIFORMS_GLSL = /* glsl */ `
uniform vec3 kirikomiEye;        // camera position - sphere centre, in sphere radii
uniform float kirikomiEyeC;      // |eye|^2 - 1 (float64 on the CPU)
uniform vec3 kirikomiRight;      // camera basis, world orientation, unit
uniform vec3 kirikomiUp;
uniform vec3 kirikomiForward;
uniform vec2 kirikomiTan;        // (tan(fov/2) * aspect, tan(fov/2))
uniform vec4 kirikomiViewport;   // x, y, width, height of the frame in drawing-buffer pixels
uniform vec3 kirikomiA;          // head up A, world, unit
uniform vec3 kirikomiF;          // cut direction F = E x A (eq 2.6)
uniform float kirikomiCentre;    // f (eq 2.2)
uniform float kirikomiMCut;      // m + n (eqs 2.5, 2.9)
uniform float kirikomiHalfWidth; // e / 2
uniform vec3 kirikomiColor;      // band colour, linear RGB
uniform float kirikomiOpacity;
uniform float kirikomiEnabled;   // 0: no band (the scene does not call for the highlight effect)
uniform float kirikomiUseMask;   // 0: the mask effect is off
uniform sampler2D kirikomiMask;
`;

export const BAND_FUNCTIONS_GLSL = /* glsl */ `
// x = A.N - f at the sphere point seen through a pixel centre, and e*g/2 there; false when the ray misses.
bool kirikomiBandAt(vec2 pixel, out float x, out float halfWidth) {
  vec2 ndc = (pixel - kirikomiViewport.xy) / kirikomiViewport.zw * 2.0 - 1.0;
  vec3 d = normalize(kirikomiForward + ndc.x * kirikomiTan.x * kirikomiRight + ndc.y * kirikomiTan.y * kirikomiUp);
  // Haines et al. 2019: discriminant from the centre's distance to the ray line, near root as c / q
  float b = -dot(d, kirikomiEye);
  vec3 perp = kirikomiEye + b * d;
  float disc = 1.0 - dot(perp, perp);
  x = 0.0;
  halfWidth = 0.0;
  if (!(disc >= 0.0 && b > 0.0)) return false;
  float t = kirikomiEyeC / (b + sqrt(max(disc, 0.0)));
  vec3 n = kirikomiEye + t * d;  // on the unit sphere: the unit normal N
  x = dot(kirikomiA, n) - kirikomiCentre;
  float l = (dot(kirikomiF, n) + 1.0) * 0.5;           // (2.7)
  halfWidth = min(l - kirikomiMCut, 1.0) * kirikomiHalfWidth;  // (2.5): e*g/2
  return true;
}

bool kirikomiInFrame(vec2 pixel) {
  vec2 p = pixel - kirikomiViewport.xy;
  return p.x > 0.0 && p.y > 0.0 && p.x < kirikomiViewport.z && p.y < kirikomiViewport.w;
}

// larger |x - x_neighbour| of the two neighbours along one axis that see the sphere (-1: none)
float kirikomiDifference(vec2 pixel, vec2 step, float x) {
  float best = -1.0;
  float xn, hwn;
  if (kirikomiInFrame(pixel - step) && kirikomiBandAt(pixel - step, xn, hwn)) best = max(best, abs(x - xn));
  if (kirikomiInFrame(pixel + step) && kirikomiBandAt(pixel + step, xn, hwn)) best = max(best, abs(xn - x));
  return max(best, 0.0);
}

// fraction of this pixel the band |x| < e*g/2 covers (render/effects.py slab_coverage)
float kirikomiCoverage(vec2 pixel) {
  float x, hw;
  if (!kirikomiBandAt(pixel, x, hw)) return 0.0;
  float w = kirikomiDifference(pixel, vec2(1.0, 0.0), x) + kirikomiDifference(pixel, vec2(0.0, 1.0), x);
  hw = max(hw, 0.0);
  if (w > 0.0) return clamp((min(x + w / 2.0, hw) - max(x - w / 2.0, -hw)) / w, 0.0, 1.0);
  return abs(x) < hw ? 1.0 : 0.0;
}

float kirikomiMaskAt(vec2 uv) {
  if (kirikomiUseMask < 0.5) return 1.0;
  ivec2 size = textureSize(kirikomiMask, 0);
  ivec2 texel = clamp(ivec2(floor(fract(uv) * vec2(size))), ivec2(0), size - 1);  // nearest, repeat
  return texelFetch(kirikomiMask, texel, 0).r;
}

// band opacity at this fragment of hair: coverage x mask x opacity
float kirikomiAlpha(vec2 maskUv) {
  if (kirikomiEnabled < 0.5) return 0.0;
  return kirikomiCoverage(gl_FragCoord.xy) * kirikomiMaskAt(maskUv) * kirikomiOpacity;
}
`;

/** A fresh set of the band's uniforms (shared by every hair material of one character). */
function bandUniforms() {
  return {
    kirikomiEye: { value: new THREE.Vector3(0, 0, 5) },
    kirikomiEyeC: { value: 24 },
    kirikomiRight: { value: new THREE.Vector3(1, 0, 0) },
    kirikomiUp: { value: new THREE.Vector3(0, 1, 0) },
    kirikomiForward: { value: new THREE.Vector3(0, 0, -1) },
    kirikomiTan: { value: new THREE.Vector2(0.27, 0.27) },
    kirikomiViewport: { value: new THREE.Vector4(0, 0, 1, 1) },
    kirikomiA: { value: new THREE.Vector3(0, 1, 0) },
    kirikomiF: { value: new THREE.Vector3(0, 0, 0) },
    kirikomiCentre: { value: 0.45 },
    kirikomiMCut: { value: 0 },
    kirikomiHalfWidth: { value: 0.15 },
    kirikomiColor: { value: new THREE.Vector3(1, 1, 1) },
    kirikomiOpacity: { value: 0.8 },
    kirikomiEnabled: { value: 1 },
    kirikomiUseMask: { value: 1 },
  };
}

// ------------------------------------------------------------------------------------------------
// The preview shading (render/effects.py BaseShading): what `kirikomi preview` shows
// ------------------------------------------------------------------------------------------------
const PREVIEW_VERTEX = /* glsl */ `
#include <common>
#include <morphtarget_pars_vertex>
#include <skinning_pars_vertex>
attribute vec2 kirikomiBaseUv;
attribute vec2 kirikomiUv;
varying vec3 vWorldNormal;
varying vec2 vBaseUv;
varying vec2 vMaskUv;
void main() {
  #include <beginnormal_vertex>
  #include <morphinstance_vertex>
  #include <morphnormal_vertex>
  #include <skinbase_vertex>
  #include <skinnormal_vertex>
  #include <defaultnormal_vertex>
  #include <begin_vertex>
  #include <morphtarget_vertex>
  #include <skinning_vertex>
  #include <project_vertex>
  // world-space normal: the view-space normal (normal matrix applied) turned back by the view matrix
  vWorldNormal = normalize((vec4(transformedNormal, 0.0) * viewMatrix).xyz);
  vBaseUv = kirikomiBaseUv;
  vMaskUv = kirikomiUv;
}
`;

const PREVIEW_FRAGMENT = /* glsl */ `
${BAND_UNIFORMS_GLSL}
// KIRIKOMI_HAIR and KIRIKOMI_MAP are compile-time: a software rasteriser (SwiftShader) runs both sides of a
// branch on a uniform, so the band costs nothing on other meshes only when it is not compiled into them
uniform vec3 baseColor;        // material colour, linear
uniform sampler2D baseMap;     // base colour texture (sRGB texture: texelFetch returns linear)
uniform vec3 keyLight;         // camera-fixed key light, unit
uniform float shade;           // 1: two-tone toon (effect 'base'); 0: flat material colours
varying vec3 vWorldNormal;
varying vec2 vBaseUv;
varying vec2 vMaskUv;
${BAND_FUNCTIONS_GLSL}
vec3 kirikomiEncodeSrgb(vec3 c) {
  c = clamp(c, 0.0, 1.0);
  return mix(1.055 * pow(c, vec3(1.0 / 2.4)) - 0.055, c * 12.92, vec3(lessThanEqual(c, vec3(0.0031308))));
}
void main() {
  vec3 base = baseColor;
#ifdef KIRIKOMI_MAP
  ivec2 size = textureSize(baseMap, 0);
  ivec2 texel = clamp(ivec2(floor(fract(vBaseUv) * vec2(size))), ivec2(0), size - 1);
  base *= texelFetch(baseMap, texel, 0).rgb;
#endif
  vec3 c = base;
  if (shade > 0.5) {
    vec2 ndc = (gl_FragCoord.xy - kirikomiViewport.xy) / kirikomiViewport.zw * 2.0 - 1.0;
    vec3 ray = kirikomiForward + ndc.x * kirikomiTan.x * kirikomiRight + ndc.y * kirikomiTan.y * kirikomiUp;
    vec3 n = normalize(vWorldNormal);
    if (dot(n, ray) > 0.0) n = -n;  // facing the camera, as the reference renderer's normals
    float tone = dot(keyLight, n) > 0.1 ? 1.0 : 0.62;
    float r = clamp(1.0 + dot(kirikomiForward, n), 0.0, 1.0);
    float rim = (r * r) * (r * r) * 0.12;
    c = base * tone + rim;
  }
#ifdef KIRIKOMI_HAIR
  c += (kirikomiColor - c) * kirikomiAlpha(vMaskUv);
#endif
  gl_FragColor = vec4(kirikomiEncodeSrgb(c), 1.0);
}
`;

function ensureAttribute(geometry, name, sourceName) {
  const source = sourceName && geometry.getAttribute(sourceName);
  if (source) {
    geometry.setAttribute(name, source);
  } else if (!geometry.getAttribute(name)) {
    const count = geometry.getAttribute('position').count;
    geometry.setAttribute(name, new THREE.BufferAttribute(new Float32Array(count * 2), 2));
  }
}

function nearest(texture) {
  texture.magFilter = THREE.NearestFilter;
  texture.minFilter = THREE.NearestFilter;
  texture.generateMipmaps = false;
  texture.needsUpdate = true;
  return texture;
}

/** The glTF name of a TEXCOORD set as GLTFLoader names the attribute. */
export function uvAttributeName(texCoord) {
  return texCoord === 0 ? 'uv' : `uv${texCoord}`;
}

// ------------------------------------------------------------------------------------------------
// The band on one loaded character
// ------------------------------------------------------------------------------------------------
export class KirikomiHighlight {
  /**
   * @param {object} extension the KIRIKOMI_hair_highlight object (sphere, head, world_up, parameters, hair).
   * @param {Array<{mesh: THREE.Mesh, mask: THREE.Texture, uvAttribute: string, entry: object}>} hair
   *   the hair primitives with their mask texture and the attribute holding the mask's TEXCOORD set.
   * @param {THREE.Object3D} follow the object whose motion the sphere and head frame follow (the head node,
   *   else the scene root), as the reference renderer's --time does.
   * @param {function} materialIndex optional: a three.js material -> its glTF material index (undefined for a
   *   primitive without a material, which the preview draws in the reference renderer's 0.8 grey).
   */
  constructor(extension, hair, follow, materialIndex = null) {
    this.extension = extension;
    // the glTF material index of a three.js material, undefined for GLTFLoader's default material
    this.materialIndex = materialIndex;
    this.hair = hair;
    this.follow = follow || null;
    this.params = { ...extension.parameters };
    this.effects = [...(extension.effects || ['base', 'highlight', 'mask'])];
    /** false: draw no band at all, whatever the effects (the studio before any hair is chosen) */
    this.enabled = true;
    this.restSphere = { center: [...extension.sphere.center], radius: extension.sphere.radius };
    this.restFrame = headFrame(extension.head.up, extension.head.forward);
    this.worldUp = unit(extension.world_up || [0, 1, 0]);
    this.uniforms = bandUniforms();
    this.motion = null; // an explicit 4x4 (THREE.Matrix4) overrides following `follow`
    this.lastTerms = null;
    this.materials = [];
    this._restInverse = new THREE.Matrix4();
    this.captureRest();
  }

  /** Take the follow object's current world matrix as the rest pose (call after moving it on purpose). */
  captureRest() {
    if (!this.follow) return;
    this.follow.updateWorldMatrix(true, false);
    this._restInverse.copy(this.follow.matrixWorld).invert();
  }

  /** Set band parameters by name ({width: 0.2, color: [r, g, b] linear, ...}) and optionally the effects. */
  setParams(values, effects) {
    Object.assign(this.params, values);
    if (effects) this.effects = [...effects];
  }

  /** Set the rest-pose sphere: centre [x, y, z] in world space, radius in world units. */
  setSphere(center, radius) {
    this.restSphere = { center: [...center], radius };
  }

  /** The head's motion from rest, 4x4 (column vectors), as pipeline.head_motion gives it. */
  headMotion() {
    if (this.motion) return this.motion;
    if (!this.follow) return new THREE.Matrix4();
    this.follow.updateWorldMatrix(true, false);
    return new THREE.Matrix4().multiplyMatrices(this.follow.matrixWorld, this._restInverse);
  }

  /** The sphere and head frame at the current pose: setup.HighlightSetup.posed. */
  posed() {
    const e = this.headMotion().elements; // column-major
    const lin = (v) => [e[0] * v[0] + e[4] * v[1] + e[8] * v[2], e[1] * v[0] + e[5] * v[1] + e[9] * v[2],
      e[2] * v[0] + e[6] * v[1] + e[10] * v[2]];
    const det = e[0] * (e[5] * e[10] - e[9] * e[6]) - e[4] * (e[1] * e[10] - e[9] * e[2])
      + e[8] * (e[1] * e[6] - e[5] * e[2]);
    const s = Math.cbrt(Math.abs(det)) || 1;
    const c = this.restSphere.center;
    return {
      center: add(lin(c), [e[12], e[13], e[14]]),
      radius: this.restSphere.radius * s,
      frame: headFrame(lin(this.restFrame.up), lin(this.restFrame.forward)),
    };
  }

  /**
   * Per frame: the view terms from the camera, written into the shaders' uniforms. The frame covers the
   * renderer's whole drawing buffer unless `viewport` ({x, y, width, height} in drawing-buffer pixels) says.
   * Returns the terms ({f, F, m, k, kb}) and the posed sphere and frame.
   */
  update(camera, renderer, viewport) {
    const u = this.uniforms;
    const cam = cameraVectors(camera);
    const posed = this.posed();
    const terms = viewTerms(this.params, posed.frame.up, posed.frame.forward, this.worldUp, cam.eye, posed.center,
      cam.up, cam.forward);
    const eye = scale(sub(cam.eye, posed.center), 1 / posed.radius);
    u.kirikomiEye.value.set(...eye);
    u.kirikomiEyeC.value = dot(eye, eye) - 1;
    u.kirikomiRight.value.set(...cam.right);
    u.kirikomiUp.value.set(...cam.up);
    u.kirikomiForward.value.set(...cam.forward);
    const tan = Math.tan(THREE.MathUtils.degToRad(camera.fov) / 2) / (camera.zoom || 1);
    u.kirikomiTan.value.set(tan * camera.aspect, tan);
    if (viewport) {
      u.kirikomiViewport.value.set(viewport.x, viewport.y, viewport.width, viewport.height);
    } else if (renderer) {
      const size = renderer.getDrawingBufferSize(new THREE.Vector2());
      u.kirikomiViewport.value.set(0, 0, size.x, size.y);
    }
    u.kirikomiA.value.set(...posed.frame.up);
    u.kirikomiF.value.set(...terms.F);
    u.kirikomiCentre.value = terms.f;
    u.kirikomiMCut.value = terms.m + this.params.cut;
    u.kirikomiHalfWidth.value = this.params.width * 0.5;
    u.kirikomiColor.value.set(...this.params.color);
    u.kirikomiOpacity.value = this.params.opacity;
    u.kirikomiEnabled.value = this.enabled !== false && this.effects.includes('highlight') ? 1 : 0;
    u.kirikomiUseMask.value = this.effects.includes('mask') ? 1 : 0;
    const light = unit(add(add(scale(cam.right, -0.45), scale(cam.up, 0.55)), scale(cam.forward, -0.70)));
    for (const m of this.materials) {
      if (m.uniforms && m.uniforms.keyLight) {
        m.uniforms.keyLight.value.set(...light);
        m.uniforms.shade.value = this.effects.includes('base') ? 1 : 0;
      }
    }
    this.lastTerms = { ...terms, sphere: { center: posed.center, radius: posed.radius }, frame: posed.frame };
    return this.lastTerms;
  }

  /**
   * Integrator mode: the hair's own materials (MeshStandardMaterial, MToon ...) get the band composited over
   * their lit colour in linear light, before three.js's tone mapping and output encoding.
   */
  patchMaterials() {
    for (const h of this.hair) {
      ensureAttribute(h.mesh.geometry, 'kirikomiUv', h.uvAttribute);
      const uniforms = { ...this.uniforms, kirikomiMask: { value: h.mask } };
      // a mesh may draw with several materials (three-vrm adds MToon outlines as a second one): patch each
      const sources = Array.isArray(h.mesh.material) ? h.mesh.material : [h.mesh.material];
      const patched = sources.map((source) => this._patched(source, uniforms));
      h.mesh.material = Array.isArray(h.mesh.material) ? patched : patched[0];
    }
  }

  _patched(source, uniforms) {
    {
      const material = source.clone();
      const own = material.onBeforeCompile; // MToon sets its defines there: run it first
      material.onBeforeCompile = (shader, renderer) => {
        if (own) own.call(material, shader, renderer);
        // three.js's lit materials and three-vrm's MToon all end in <tonemapping_fragment> with gl_FragColor
        // holding the linear lit colour: the band goes in just before tone mapping and output encoding
        const hooks = ['#include <common>', '#include <begin_vertex>', '#include <tonemapping_fragment>'];
        if (!hooks.every((h) => (shader.vertexShader + shader.fragmentShader).includes(h))) {
          throw new Error(`${EXTENSION}: cannot patch material '${material.name}' (${material.type}): its shader lacks `
            + hooks.join(', '));
        }
        Object.assign(shader.uniforms, uniforms);
        shader.vertexShader = shader.vertexShader
          .replace('#include <common>', '#include <common>\nattribute vec2 kirikomiUv;\nvarying vec2 vKirikomiUv;')
          .replace('#include <begin_vertex>', '#include <begin_vertex>\nvKirikomiUv = kirikomiUv;');
        shader.fragmentShader = shader.fragmentShader
          .replace('#include <common>', `#include <common>\n${BAND_UNIFORMS_GLSL}\nvarying vec2 vKirikomiUv;\n`
            + BAND_FUNCTIONS_GLSL)
          .replace('#include <tonemapping_fragment>', 'gl_FragColor.rgb += (kirikomiColor - gl_FragColor.rgb) '
            + '* kirikomiAlpha(vKirikomiUv);\n#include <tonemapping_fragment>');
      };
      const key = source.customProgramCacheKey ? source.customProgramCacheKey() : '';
      material.customProgramCacheKey = () => `${key}|kirikomi-hair`;
      this.materials.push(material);
      return material;
    }
  }

  /**
   * Preview mode (the studio): every mesh under `root` is drawn as the reference renderer's previews are
   * (two-tone toon, camera-fixed key light and rim, base colour x texture sampled nearest), the hair with
   * the band. Output is sRGB-encoded in the shader; draw without antialiasing at pixel ratio 1 to compare
   * pixel for pixel with `kirikomi preview`.
   */
  usePreviewShading(root) {
    const hairByMesh = new Map(this.hair.map((h) => [h.mesh, h]));
    root.traverse((object) => {
      if (!object.isMesh) return;
      const source = Array.isArray(object.material) ? object.material[0] : object.material;
      const hair = hairByMesh.get(object);
      const map = source && source.map ? nearest(source.map) : null;
      ensureAttribute(object.geometry, 'kirikomiBaseUv', map ? uvAttributeName(source.map.channel || 0) : null);
      ensureAttribute(object.geometry, 'kirikomiUv', hair ? hair.uvAttribute : null);
      if (!object.geometry.getAttribute('normal')) object.geometry.computeVertexNormals();
      // a primitive without a material: glTF's default is white, the reference renderer's 0.8 grey
      const unmaterialed = this.materialIndex && source && this.materialIndex(source) === undefined;
      const color = source && source.color && !unmaterialed ? source.color : new THREE.Color(0.8, 0.8, 0.8);
      const material = new THREE.ShaderMaterial({
        vertexShader: PREVIEW_VERTEX,
        fragmentShader: PREVIEW_FRAGMENT,
        uniforms: {
          ...this.uniforms,
          kirikomiMask: { value: hair ? hair.mask : null },
          baseColor: { value: new THREE.Vector3(color.r, color.g, color.b) },
          baseMap: { value: map },
          keyLight: { value: new THREE.Vector3(0, 0, 1) },
          shade: { value: 1 },
        },
        defines: { ...(hair ? { KIRIKOMI_HAIR: '' } : {}), ...(map ? { KIRIKOMI_MAP: '' } : {}) },
        side: THREE.DoubleSide, // the reference renderer's rays see both faces
      });
      material.userData.kirikomiSource = source;
      object.material = material;
      this.materials.push(material);
    });
  }
}

// ------------------------------------------------------------------------------------------------
// The GLTFLoader plugin
// ------------------------------------------------------------------------------------------------
export class KirikomiHighlightPlugin {
  constructor(parser) {
    this.parser = parser;
    this.name = EXTENSION;
  }

  async afterRoot(result) {
    const extension = this.parser.json.extensions && this.parser.json.extensions[EXTENSION];
    if (!extension) return;
    const associations = this.parser.associations;
    const meshes = [];
    let follow = null;
    result.scene.traverse((object) => {
      const ref = associations.get(object);
      if (!ref) return;
      if (object.isMesh && ref.meshes !== undefined) meshes.push({ object, mesh: ref.meshes, primitive: ref.primitives ?? 0 });
      if (extension.head && extension.head.node !== undefined && ref.nodes === extension.head.node) follow = object;
    });
    const hair = [];
    for (const entry of extension.hair) {
      const mask = nearest(await this.parser.getDependency('texture', entry.mask.index));
      mask.colorSpace = THREE.NoColorSpace; // a mask is data, not colour
      const uvAttribute = uvAttributeName(entry.mask.texCoord || 0);
      for (const m of meshes) {
        if (m.mesh === entry.mesh && m.primitive === entry.primitive) hair.push({ mesh: m.object, mask, uvAttribute, entry });
      }
    }
    const materialIndex = (material) => (associations.get(material) || {}).materials;
    result.userData.kirikomi = new KirikomiHighlight(extension, hair, follow || result.scene, materialIndex);
  }
}
