// esbuild entry for the vendored three.js subset the hoflow viewer uses (see BUILD.md).
export {
  WebGLRenderer, Scene, PerspectiveCamera, Color, Fog, Vector3, Matrix4, Box3, Sphere,
  BufferGeometry, BufferAttribute, Float32BufferAttribute, Mesh, MeshStandardMaterial,
  MeshPhongMaterial, MeshBasicMaterial, LineBasicMaterial, LineSegments, Group,
  AmbientLight, HemisphereLight, DirectionalLight, PlaneGeometry, CircleGeometry, GridHelper,
  DoubleSide, FrontSide, SRGBColorSpace, PCFSoftShadowMap, ShadowMaterial, ACESFilmicToneMapping,
  NoToneMapping, Object3D, Clock, Quaternion, Euler, MathUtils, REVISION
} from 'three';
export { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';
