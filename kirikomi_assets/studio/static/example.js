// Minimal example of kirikomi_highlight.js (see example.html): a lit three.js scene whose hair materials get
// the band composited in linear light before three.js's output encoding.
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { KirikomiHighlightPlugin } from './kirikomi_highlight.js';

const canvas = document.getElementById('kirikomi-view');
const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
renderer.setSize(window.innerWidth, window.innerHeight);
const scene = new THREE.Scene();
scene.background = new THREE.Color(0xc8ccd4);
scene.add(new THREE.HemisphereLight(0xffffff, 0x667788, 1.5));
const sun = new THREE.DirectionalLight(0xffffff, 2.0);
sun.position.set(1, 2, 3);
scene.add(sun);
const camera = new THREE.PerspectiveCamera(30, window.innerWidth / window.innerHeight, 0.01, 100);
const controls = new OrbitControls(camera, canvas);

// 1. register the plugin: it reads parser.json.extensions.KIRIKOMI_hair_highlight
const loader = new GLTFLoader();
loader.register((parser) => new KirikomiHighlightPlugin(parser));
// the studio serves its session's model at /asset/model.glb; from any other server name one with ?model=
const url = new URLSearchParams(location.search).get('model') || '/asset/model.glb';
const gltf = await loader.loadAsync(url);
scene.add(gltf.scene);

// 2. the band: gltf.userData.kirikomi holds the extension's sphere, head frame, parameters and hair primitives;
// a file without the extension has none: it is drawn as it is (an engine must load it unchanged too)
const band = gltf.userData.kirikomi;
if (band) {
  band.patchMaterials();
  window.kirikomiBand = band; // for the console: kirikomiBand.setParams({width: 0.2})
  // frame the head: the sphere centre, seen from the front (B) at the distance the previews use
  const { center, radius } = band.restSphere;
  const forward = band.restFrame.forward;
  const distance = 1.75 * radius / Math.sin(THREE.MathUtils.degToRad(15));
  controls.target.set(...center);
  camera.position.set(...center.map((c, k) => c + distance * forward[k]));
} else {
  document.getElementById('kirikomi-message').textContent =
    `${url}: no KIRIKOMI_hair_highlight extension (run kirikomi process on it); drawn without the band`;
  const box = new THREE.Box3().setFromObject(gltf.scene);
  const size = box.getSize(new THREE.Vector3()).length() || 1;
  controls.target.copy(box.getCenter(new THREE.Vector3()));
  camera.position.copy(controls.target).add(new THREE.Vector3(0, 0, 1.5 * size));
}
controls.update();

window.addEventListener('resize', () => {
  renderer.setSize(window.innerWidth, window.innerHeight);
  camera.aspect = window.innerWidth / window.innerHeight;
  camera.updateProjectionMatrix();
});

// 3. every frame: per-view terms from the camera (eqs 2.2-2.9), then draw
renderer.setAnimationLoop(() => {
  controls.update();
  if (band) band.update(camera, renderer);
  renderer.render(scene, camera);
  document.documentElement.dataset.kirikomiReady = '1';
});
