// The live 3D preview in raw WebGL 2: a lit plane and a sphere with the material's maps. Albedo (sRGB), tangent-space
// normal mapping at the material's normal strength, GGX (Cook-Torrance) specular driven by the roughness map, the
// height map as a displacement of the material's height scale, ambient occlusion on the sky light, one directional
// light the user drags, and a 2x2 tiling switch that shows whether the seams are gone.

const VERTEX_SHADER = `#version 300 es
layout(location = 0) in vec3 aPosition;
layout(location = 1) in vec3 aNormal;
layout(location = 2) in vec3 aTangent;
layout(location = 3) in vec2 aUv;
uniform mat4 uModel;
uniform mat4 uViewProjection;
uniform vec2 uUvScale;      // tiling: the uv range the object spans
uniform float uDisplacement; // object units from height 0 to 1 (height 0.5 stays put)
uniform sampler2D uHeight;
out vec3 vWorld;
out vec3 vNormal;
out vec3 vTangent;
out vec2 vUv;
void main() {
  vUv = aUv * uUvScale;
  float h = textureLod(uHeight, vUv, 0.0).r;
  vec3 p = aPosition + aNormal * (h - 0.5) * uDisplacement;
  vec4 world = uModel * vec4(p, 1.0);
  vWorld = world.xyz;
  vNormal = mat3(uModel) * aNormal;   // the model matrix is a pure rotation
  vTangent = mat3(uModel) * aTangent;
  gl_Position = uViewProjection * world;
}`;

const FRAGMENT_SHADER = `#version 300 es
precision highp float;
in vec3 vWorld;
in vec3 vNormal;
in vec3 vTangent;
in vec2 vUv;
uniform sampler2D uAlbedo;
uniform sampler2D uNormalMap;
uniform sampler2D uRoughness;
uniform sampler2D uOcclusion;
uniform float uNormalStrength; // scales the normal map's tilt, as glTF normalTexture.scale and three.js normalScale
uniform vec3 uLightDirection; // toward the light, world space, unit
uniform vec3 uLightColor;
uniform vec3 uCameraPosition;
uniform float uGreenSign;     // +1 OpenGL normal maps (+Y up), -1 DirectX
out vec4 outColor;
const float PI = 3.14159265;

vec3 srgbToLinear(vec3 c) { return pow(c, vec3(2.2)); }

void main() {
  vec3 N = normalize(vNormal);
  vec3 T = normalize(vTangent - N * dot(N, vTangent)); // Gram-Schmidt: keep the frame orthonormal
  vec3 B = cross(N, T);                               // texture +v (image up) on both meshes
  vec3 m = texture(uNormalMap, vUv).xyz * 2.0 - 1.0;
  m.y *= uGreenSign;
  m.xy *= uNormalStrength;
  vec3 n = normalize(mat3(T, B, N) * m);

  vec3 albedo = srgbToLinear(texture(uAlbedo, vUv).rgb);
  float roughness = clamp(texture(uRoughness, vUv).r, 0.045, 1.0);
  float a = roughness * roughness; // perceptual roughness -> GGX alpha

  vec3 V = normalize(uCameraPosition - vWorld);
  vec3 L = uLightDirection;
  vec3 H = normalize(V + L);
  float NdotL = max(dot(n, L), 0.0);
  float NdotV = max(dot(n, V), 1e-4);
  float NdotH = max(dot(n, H), 0.0);
  float VdotH = max(dot(V, H), 0.0);

  float a2 = a * a;
  float d = NdotH * NdotH * (a2 - 1.0) + 1.0;
  float D = a2 / (PI * d * d);                                   // GGX / Trowbridge-Reitz
  float k = (roughness + 1.0) * (roughness + 1.0) / 8.0;
  float G = NdotL / (NdotL * (1.0 - k) + k) * NdotV / (NdotV * (1.0 - k) + k); // Smith-Schlick
  vec3 F = vec3(0.04) + vec3(0.96) * pow(1.0 - VdotH, 5.0);      // Schlick, dielectric F0
  vec3 specular = D * G * F / max(4.0 * NdotL * NdotV, 1e-4);
  vec3 diffuse = (1.0 - F) * albedo / PI;

  // The geometric normal decides shadowing, so the normal map cannot light the far side.
  float facing = smoothstep(-0.05, 0.15, dot(N, L));
  vec3 direct = (diffuse + specular) * uLightColor * NdotL * facing;
  vec3 sky = mix(vec3(0.035, 0.03, 0.028), vec3(0.10, 0.115, 0.14), n.y * 0.5 + 0.5);
  // Occlusion dims the sky light only: a direct light's shadowing is the geometry's (glTF applies it the same way).
  vec3 color = direct + albedo * sky * texture(uOcclusion, vUv).r;

  color = color / (1.0 + color);                // Reinhard tone map
  outColor = vec4(pow(color, vec3(1.0 / 2.2)), 1.0);
}`;

const LIGHT_VERTEX_SHADER = `#version 300 es
uniform mat4 uViewProjection;
uniform vec3 uPosition;
uniform float uSize;
void main() { gl_Position = uViewProjection * vec4(uPosition, 1.0); gl_PointSize = uSize; }`;

const LIGHT_FRAGMENT_SHADER = `#version 300 es
precision mediump float;
out vec4 outColor;
void main() {
  float r = length(gl_PointCoord - 0.5) * 2.0;
  if (r > 1.0) discard;
  outColor = vec4(mix(vec3(1.0, 0.97, 0.85), vec3(1.0, 0.75, 0.35), r), 1.0);
}`;

const DEFAULT_LIGHT = { azimuth: -0.7, elevation: 0.6 }; // radians: from the upper left, in front
const DEFAULT_HEIGHT_SCALE = 0.02; // material.json's height_scale when a result does not say (material widths)
const WHITE = [255, 255, 255, 255];
const CAMERA_DISTANCE = 3.2;

export class MaterialPreview {
  /** @param {HTMLCanvasElement} canvas @param {(text: string) => void} onLight told the light's direction */
  constructor(canvas, onLight = () => {}) {
    this.canvas = canvas;
    this.onLight = onLight;
    // preserveDrawingBuffer keeps the last frame readable (screenshots, toDataURL) between our on-demand renders.
    const gl = canvas.getContext("webgl2", { antialias: true, preserveDrawingBuffer: true });
    this.gl = gl;
    if (!gl) return;
    this.program = linkProgram(gl, VERTEX_SHADER, FRAGMENT_SHADER);
    this.lightProgram = linkProgram(gl, LIGHT_VERTEX_SHADER, LIGHT_FRAGMENT_SHADER);
    this.uniforms = uniformLocations(gl, this.program);
    this.lightUniforms = uniformLocations(gl, this.lightProgram);
    this.plane = uploadMesh(gl, planeMesh(160));
    this.sphere = uploadMesh(gl, sphereMesh(128, 64));
    this.anisotropy = gl.getExtension("EXT_texture_filter_anisotropic");
    this.textures = {
      albedo: solidTexture(gl, [150, 150, 150, 255]),
      normal: solidTexture(gl, [128, 128, 255, 255]),
      roughness: solidTexture(gl, [128, 128, 128, 255]),
      height: solidTexture(gl, [128, 128, 128, 255]),
      ao: solidTexture(gl, [255, 255, 255, 255]),
    };
    this.greenSign = 1;
    this.normalStrength = 1;
    this.heightScale = DEFAULT_HEIGHT_SCALE;
    this.tiles = 1;
    this.light = { ...DEFAULT_LIGHT };
    this.frame = 0;
    this.hasMaps = false;
    this.bindInput();
    new ResizeObserver(() => this.draw()).observe(canvas);
    this.reportLight();
  }

  get supported() {
    return Boolean(this.gl);
  }

  /**
   * Use the maps of a finished extraction.
   * @param {Record<"albedo"|"normal"|"roughness"|"height"|"ao", HTMLImageElement>} maps decoded map images (ao
   *   may be left out: no occlusion)
   * @param {"opengl"|"directx"} normalConvention how the normal map's green channel points
   * @param {{normalStrength?: number, heightScale?: number}} view material.json's normal_strength and height_scale
   */
  setMaps(maps, normalConvention = "opengl", view = {}) {
    if (!this.gl) return;
    const all = { ao: null, ...maps };
    for (const [name, image] of Object.entries(all)) {
      this.gl.deleteTexture(this.textures[name]);
      this.textures[name] = image ? imageTexture(this.gl, image, this.anisotropy) : solidTexture(this.gl, WHITE);
    }
    this.greenSign = normalConvention === "directx" ? -1 : 1;
    this.normalStrength = Number.isFinite(view.normalStrength) ? view.normalStrength : 1;
    this.heightScale = Number.isFinite(view.heightScale) ? view.heightScale : DEFAULT_HEIGHT_SCALE;
    this.hasMaps = true;
    this.draw();
  }

  setTiling(tiles) {
    this.tiles = tiles;
    this.draw();
  }

  resetLight() {
    this.light = { ...DEFAULT_LIGHT };
    this.reportLight();
    this.draw();
  }

  moveLight(dAzimuth, dElevation) {
    this.light.azimuth = wrapAngle(this.light.azimuth + dAzimuth);
    this.light.elevation = Math.min(Math.max(this.light.elevation + dElevation, -0.3), 1.55);
    this.reportLight();
    this.draw();
  }

  reportLight() {
    const deg = (r) => Math.round((r * 180) / Math.PI);
    this.onLight(`Light: azimuth ${deg(this.light.azimuth)}°, elevation ${deg(this.light.elevation)}°`);
  }

  lightDirection() {
    const { azimuth, elevation } = this.light;
    return [Math.cos(elevation) * Math.sin(azimuth), Math.sin(elevation), Math.cos(elevation) * Math.cos(azimuth)];
  }

  bindInput() {
    let last = null;
    this.canvas.addEventListener("pointerdown", (e) => {
      last = [e.clientX, e.clientY];
      this.canvas.setPointerCapture(e.pointerId);
    });
    this.canvas.addEventListener("pointermove", (e) => {
      if (!last) return;
      const speed = 4 / Math.max(this.canvas.clientWidth, 1); // a drag across the canvas turns the light ~230°
      this.moveLight((e.clientX - last[0]) * speed, -(e.clientY - last[1]) * speed);
      last = [e.clientX, e.clientY];
    });
    const end = () => {
      last = null;
    };
    this.canvas.addEventListener("pointerup", end);
    this.canvas.addEventListener("pointercancel", end);
    this.canvas.addEventListener("keydown", (e) => {
      const step = e.shiftKey ? 0.3 : 0.08;
      const moves = { ArrowLeft: [-step, 0], ArrowRight: [step, 0], ArrowUp: [0, step], ArrowDown: [0, -step] };
      if (!(e.key in moves)) return;
      e.preventDefault();
      this.moveLight(...moves[e.key]);
    });
  }

  draw() {
    if (!this.gl || this.frame) return;
    this.frame = requestAnimationFrame(() => {
      this.frame = 0;
      this.render();
    });
  }

  render() {
    const { gl, canvas } = this;
    const dpr = window.devicePixelRatio || 1;
    const width = Math.max(1, Math.round(canvas.clientWidth * dpr));
    const height = Math.max(1, Math.round(canvas.clientHeight * dpr));
    if (canvas.width !== width || canvas.height !== height) {
      canvas.width = width;
      canvas.height = height;
    }
    gl.disable(gl.SCISSOR_TEST);
    gl.clearColor(0.047, 0.059, 0.071, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    gl.enable(gl.DEPTH_TEST);
    gl.enable(gl.CULL_FACE);
    gl.enable(gl.SCISSOR_TEST);

    // Side by side on a wide canvas, stacked on a square (phone) one.
    const sideBySide = width >= height * 1.5;
    const views = sideBySide
      ? [[0, 0, Math.floor(width / 2), height], [Math.floor(width / 2), 0, width - Math.floor(width / 2), height]]
      : [[0, Math.floor(height / 2), width, height - Math.floor(height / 2)], [0, 0, width, Math.floor(height / 2)]];
    // The height scale is in material widths: one repeat of the texture spans 2 / tiles units of the plane and
    // pi / tiles of the sphere's equator, so the relief keeps its proportion to the texture at any tiling.
    const plane = {
      mesh: this.plane,
      model: rotationX(-0.6),
      uvScale: [this.tiles, this.tiles],
      displacement: (this.heightScale * 2) / this.tiles,
    };
    const sphere = {
      mesh: this.sphere,
      model: rotationX(0.25),
      uvScale: [2 * this.tiles, this.tiles], // the equator is twice the meridian: keep texels square
      displacement: (this.heightScale * Math.PI) / this.tiles,
    };
    [plane, sphere].forEach((object, i) => this.renderObject(object, views[i]));
  }

  renderObject(object, [x, y, w, h]) {
    const { gl, uniforms: u } = this;
    gl.viewport(x, y, w, h);
    gl.scissor(x, y, w, h);
    const eye = [0, 0, CAMERA_DISTANCE];
    const viewProjection = multiply(perspective(0.75, w / h, 0.1, 20), lookAt(eye, [0, 0, 0], [0, 1, 0]));

    gl.useProgram(this.program);
    gl.uniformMatrix4fv(u.uModel, false, object.model);
    gl.uniformMatrix4fv(u.uViewProjection, false, viewProjection);
    gl.uniform2fv(u.uUvScale, object.uvScale);
    gl.uniform1f(u.uDisplacement, this.hasMaps ? object.displacement : 0);
    gl.uniform3fv(u.uLightDirection, this.lightDirection());
    gl.uniform3fv(u.uLightColor, [3.2, 3.1, 2.95]);
    gl.uniform3fv(u.uCameraPosition, eye);
    gl.uniform1f(u.uGreenSign, this.greenSign);
    gl.uniform1f(u.uNormalStrength, this.normalStrength);
    const units = [
      ["uAlbedo", "albedo"],
      ["uNormalMap", "normal"],
      ["uRoughness", "roughness"],
      ["uHeight", "height"],
      ["uOcclusion", "ao"],
    ];
    units.forEach(([uniform, map], unit) => {
      gl.activeTexture(gl.TEXTURE0 + unit);
      gl.bindTexture(gl.TEXTURE_2D, this.textures[map]);
      gl.uniform1i(u[uniform], unit);
    });
    gl.bindVertexArray(object.mesh.vao);
    gl.drawElements(gl.TRIANGLES, object.mesh.count, gl.UNSIGNED_INT, 0);
    gl.bindVertexArray(null);

    // The light as a small sun, 1.35 units out along its direction (hidden when behind the object).
    gl.useProgram(this.lightProgram);
    gl.uniformMatrix4fv(this.lightUniforms.uViewProjection, false, viewProjection);
    gl.uniform3fv(this.lightUniforms.uPosition, this.lightDirection().map((c) => c * 1.35));
    gl.uniform1f(this.lightUniforms.uSize, Math.max(6, h * 0.04));
    gl.drawArrays(gl.POINTS, 0, 1);
  }
}

// --- meshes: interleaved position(3) normal(3) tangent(3) uv(2); uv v grows toward the image's top --------------

/** A [-1, 1]^2 plane in z = 0 facing +z, `n` x `n` quads (dense enough to show the height displacement). */
function planeMesh(n) {
  const vertices = [];
  for (let j = 0; j <= n; j++) {
    for (let i = 0; i <= n; i++) {
      const u = i / n;
      const v = j / n;
      vertices.push(u * 2 - 1, v * 2 - 1, 0, 0, 0, 1, 1, 0, 0, u, v);
    }
  }
  return { vertices, indices: gridIndices(n, n) };
}

/** A unit sphere; u runs around the equator (seam at the back), v from the south pole to the north pole. */
function sphereMesh(segmentsU, segmentsV) {
  const vertices = [];
  for (let j = 0; j <= segmentsV; j++) {
    const v = j / segmentsV;
    const theta = Math.PI * (1 - v); // polar angle from +y
    for (let i = 0; i <= segmentsU; i++) {
      const u = i / segmentsU;
      const phi = 2 * Math.PI * u - Math.PI; // u = 0.5 faces the camera
      const s = Math.sin(theta);
      const p = [s * Math.sin(phi), Math.cos(theta), s * Math.cos(phi)];
      const tangent = [Math.cos(phi), 0, -Math.sin(phi)]; // d p / d u, normalised (defined at the poles too)
      vertices.push(...p, ...p, ...tangent, u, v);
    }
  }
  return { vertices, indices: gridIndices(segmentsU, segmentsV) };
}

function gridIndices(nu, nv) {
  const indices = [];
  const row = nu + 1;
  for (let j = 0; j < nv; j++) {
    for (let i = 0; i < nu; i++) {
      const a = j * row + i;
      indices.push(a, a + 1, a + row + 1, a, a + row + 1, a + row); // counter-clockwise seen from outside
    }
  }
  return indices;
}

function uploadMesh(gl, { vertices, indices }) {
  const vao = gl.createVertexArray();
  gl.bindVertexArray(vao);
  gl.bindBuffer(gl.ARRAY_BUFFER, gl.createBuffer());
  gl.bufferData(gl.ARRAY_BUFFER, new Float32Array(vertices), gl.STATIC_DRAW);
  const stride = 11 * 4;
  [[0, 3, 0], [1, 3, 3], [2, 3, 6], [3, 2, 9]].forEach(([location, size, offset]) => {
    gl.enableVertexAttribArray(location);
    gl.vertexAttribPointer(location, size, gl.FLOAT, false, stride, offset * 4);
  });
  gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, gl.createBuffer());
  gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, new Uint32Array(indices), gl.STATIC_DRAW);
  gl.bindVertexArray(null);
  return { vao, count: indices.length };
}

// --- textures --------------------------------------------------------------------------------------------------

function solidTexture(gl, rgba) {
  const texture = gl.createTexture();
  gl.bindTexture(gl.TEXTURE_2D, texture);
  gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA, 1, 1, 0, gl.RGBA, gl.UNSIGNED_BYTE, new Uint8Array(rgba));
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
  return texture;
}

function imageTexture(gl, image, anisotropy) {
  const texture = gl.createTexture();
  gl.bindTexture(gl.TEXTURE_2D, texture);
  gl.pixelStorei(gl.UNPACK_FLIP_Y_WEBGL, true); // row 0 of the image becomes v = 1 (the top)
  gl.pixelStorei(gl.UNPACK_COLORSPACE_CONVERSION_WEBGL, gl.NONE); // normals and heights are data, not colours
  gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA8, gl.RGBA, gl.UNSIGNED_BYTE, image);
  gl.pixelStorei(gl.UNPACK_FLIP_Y_WEBGL, false);
  gl.generateMipmap(gl.TEXTURE_2D);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.REPEAT);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.REPEAT);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.LINEAR_MIPMAP_LINEAR);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.LINEAR);
  if (anisotropy) gl.texParameterf(gl.TEXTURE_2D, anisotropy.TEXTURE_MAX_ANISOTROPY_EXT, 8);
  return texture;
}

// --- shaders ---------------------------------------------------------------------------------------------------

function linkProgram(gl, vertexSource, fragmentSource) {
  const program = gl.createProgram();
  for (const [type, source] of [[gl.VERTEX_SHADER, vertexSource], [gl.FRAGMENT_SHADER, fragmentSource]]) {
    const shader = gl.createShader(type);
    gl.shaderSource(shader, source);
    gl.compileShader(shader);
    if (!gl.getShaderParameter(shader, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(shader));
    gl.attachShader(program, shader);
  }
  gl.linkProgram(program);
  if (!gl.getProgramParameter(program, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(program));
  return program;
}

function uniformLocations(gl, program) {
  const locations = {};
  const count = gl.getProgramParameter(program, gl.ACTIVE_UNIFORMS);
  for (let i = 0; i < count; i++) {
    const name = gl.getActiveUniform(program, i).name;
    locations[name] = gl.getUniformLocation(program, name);
  }
  return locations;
}

// --- column-major 4x4 matrices (what uniformMatrix4fv takes) ---------------------------------------------------

function multiply(a, b) {
  const out = new Float32Array(16);
  for (let col = 0; col < 4; col++) {
    for (let row = 0; row < 4; row++) {
      let sum = 0;
      for (let k = 0; k < 4; k++) sum += a[k * 4 + row] * b[col * 4 + k];
      out[col * 4 + row] = sum;
    }
  }
  return out;
}

function perspective(fovY, aspect, near, far) {
  const f = 1 / Math.tan(fovY / 2);
  const nf = 1 / (near - far);
  return new Float32Array([f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) * nf, -1, 0, 0, 2 * far * near * nf, 0]);
}

function lookAt(eye, target, up) {
  const z = normalize(eye.map((e, i) => e - target[i]));
  const x = normalize(cross(up, z));
  const y = cross(z, x);
  const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  return new Float32Array([
    x[0], y[0], z[0], 0,
    x[1], y[1], z[1], 0,
    x[2], y[2], z[2], 0,
    -dot(x, eye), -dot(y, eye), -dot(z, eye), 1,
  ]);
}

function rotationX(angle) {
  const c = Math.cos(angle);
  const s = Math.sin(angle);
  return new Float32Array([1, 0, 0, 0, 0, c, s, 0, 0, -s, c, 0, 0, 0, 0, 1]);
}

function cross(a, b) {
  return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
}

function normalize(v) {
  const length = Math.hypot(...v) || 1;
  return v.map((c) => c / length);
}

function wrapAngle(a) {
  return Math.atan2(Math.sin(a), Math.cos(a));
}
