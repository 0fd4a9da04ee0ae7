"""The shaders of :mod:`stillbox_gen.gl.context` (matte and material) and the per-scene cube map.

Used for scenes that come with materials (``stillbox_gen.world.instances.SceneDraws``;
``materials.mode = "original"``): each primitive (and each wall) is a draw of its kind's
cached mesh template (:mod:`stillbox_gen.world.mesh_templates`), placed, shaped and given its
material by per-draw uniforms (per-vertex attributes cost more vertex work on llvmpipe);
matte scenes keep the context's Lambertian program and format 3's bytes. Per fragment, in the
world frame (n: interpolated unit normal, v: towards the eye, l_i / w_i: the world-fixed
lights, shares):

    diffuse  = (1 - metal) albedo (ambient + (1 - ambient) sum_i w_i max(0, n.l_i))
    specular = (1 - ambient) sum_i w_i pi D G F / (4 (n.v)(n.l_i)) (n.l_i)   GGX, Smith-Schlick G,
                                                                          Schlick F
    colour   = exposure (diffuse + specular) + reflection F_r(n.v) env(reflect(-v, n))

in linear light: textures, base colours and the cube map are display values, decoded with
gamma 2 (``x * x``; sRGB is close to gamma 2.2, and pow() is ~3x dearer on llvmpipe), and the
colour is clamped to [0, 1] and encoded back (``sqrt``), as a renderer like Blender does with
sRGB. ``albedo`` = base colour x texture (or the base colour alone),
``F0`` = f0 (dielectric) or the albedo (metal). The diffuse term is ``albedo x irradiance``
(not ``albedo / pi``), so the specular BRDF carries the matching factor pi. ``env`` is a cube
map rendered once per scene from ``env_origin`` with the same shader minus the reflection, of
the box's walls (``SceneDraws.environment``; with ``materials.environment_objects`` of the
objects too, lit, but not of each other's reflections),
mipmapped; rough surfaces read a blurrier level (``log2(size) sqrt(alpha)``). The depth output
is the matte program's expression, the planar z-depth of the world position (which the vertex
stage computes in float32 from the template: the matte program's depth to float32 rounding).
"""

from __future__ import annotations

import numpy as np

from . import api as A
from .objects import compile_program, validate_program

#: The matte program (format 3's look, ``materials.mode = "matte"``): Lambertian from the
#: per-vertex direct light of world-fixed lights (LIT defined) or the texture colour alone.
MATTE_VERTEX = """
#version 330 core
layout(location = 0) in vec3 position;   // world frame, metres
layout(location = 1) in vec2 uv;         // u right, v up (REPEAT)
layout(location = 2) in float light;     // direct light of world-fixed lights, [0, 1]
uniform mat4 PV;                         // clip <- world, rows flipped for top-down readback
uniform vec4 zrow;                       // OpenCV camera z of a world point: dot(zrow, p)
out vec2 v_uv;
out float v_z;
out float v_light;
void main() {
    vec4 p = vec4(position, 1.0);
    gl_Position = PV * p;
    v_z = dot(zrow, p);
    v_uv = uv;
    v_light = light;
}
"""

MATTE_FRAGMENT = """
#version 330 core
in vec2 v_uv;
in float v_z;
in float v_light;
uniform sampler2D tex;
#ifdef LIT
uniform float ambient;
#endif
layout(location = 0) out vec4 color;
layout(location = 1) out float zdepth;
void main() {
    vec4 c = texture(tex, v_uv);
#ifdef LIT
    // Lambertian, lights fixed in the world (stillbox_gen.world.lighting): view-independent.
    c.rgb *= ambient + (1.0 - ambient) * v_light;
#endif
    color = vec4(c.rgb, 1.0);
    zdepth = v_z;
}
"""

MAX_LIGHTS = 8

#: The material program's vertex stage: one template per (kind, tessellation), cached on the
#: GPU (world.mesh_templates), evaluated per draw from uniforms (one draw per primitive, walls
#: per texture); ``v_id`` carries the object's id (0 = walls, i + 1 = primitive i) to the
#: fragment stage as a flat varying.
VERTEX = """
#version 330 core
layout(location = 0) in vec3 p1;         // object frame; position = p1 s.x + p2 s.y
layout(location = 1) in vec3 p2;
layout(location = 2) in vec3 n1;         // normal direction = n1 s.z + n2 s.w
layout(location = 3) in vec3 n2;
layout(location = 4) in vec2 u0;         // uv = u0 + u1 t.x + u2 t.y + developed cone term
layout(location = 5) in vec2 u1;
layout(location = 6) in vec2 u2;
layout(location = 7) in vec2 dev;
uniform mat4 PV;
uniform vec4 zrow;
uniform vec4 placement[8];  // rows 0-2: T_world_obj (3x4); 3-5: its inverse transpose; 6: s; 7: t
uniform int object_id;
out vec2 v_uv;
out float v_z;
out vec3 v_pos;
out vec3 v_nrm;
flat out int v_id;
void main() {
    vec4 s = placement[6], t = placement[7];
    vec4 q = vec4(p1 * s.x + p2 * s.y, 1.0);
    vec4 p = vec4(dot(placement[0], q), dot(placement[1], q), dot(placement[2], q), 1.0);
    vec3 n = n1 * s.z + n2 * s.w;
    float a = t.z * dev.y;
    gl_Position = PV * p;
    v_z = dot(zrow, p);
    v_uv = u0 + u1 * t.x + u2 * t.y + dev.x * vec2(sin(a), -cos(a));
    v_pos = p.xyz;
    v_nrm = vec3(dot(placement[3].xyz, n), dot(placement[4].xyz, n), dot(placement[5].xyz, n));
    v_id = object_id;
}
"""

FRAGMENT = """
#version 330 core
in vec2 v_uv;
in float v_z;
in vec3 v_pos;
in vec3 v_nrm;
uniform vec4 material[2];  // per draw (one run of faces of one material, world.materials):
                           // base rgb, texture weight; f0, roughness (GGX alpha), metal, reflection
uniform sampler2D tex;
uniform samplerCube env;
uniform vec4 lights[MAX_LIGHTS];  // xyz: unit direction towards the light; w: its share
uniform int n_lights;
uniform float ambient;
uniform float exposure;
uniform vec4 eye;                     // camera centre, world frame
uniform float use_env;                // 0 while the cube map itself is rendered
uniform float env_lod;                // log2 of the cube face size
layout(location = 0) out vec4 color;
layout(location = 1) out float zdepth;
const float PI = 3.14159265358979;
float pow5(float x) { float x2 = x * x; return x2 * x2 * x; }
void main() {
    // Colours (textures, base colours, the cube map) are display values: decoded to linear
    // light for shading (gamma 2: x * x; pow() is ~3x dearer on llvmpipe), encoded back.
    vec4 m0 = material[0], m1 = material[1];
    vec3 base = m0.rgb * m0.rgb;
    vec3 t = texture(tex, v_uv).rgb;
    vec3 albedo = mix(base, base * t * t, m0.a);
    float f0 = m1.x, a = max(m1.y, 0.002), metal = m1.z, refl = m1.w;
    vec3 n = normalize(v_nrm);
    vec3 v = normalize(eye.xyz - v_pos);
    float nv = max(dot(n, v), 1e-4);  // interpolated normals may face away at silhouettes
    vec3 F0 = mix(vec3(f0), albedo, metal);
    bool glossy = f0 > 0.0 || metal > 0.0;
    float direct = n_lights == 0 ? 1.0 : 0.0;  // no lights: unlit, as the matte program
    vec3 spec = vec3(0.0);
    float a2 = a * a, k = 0.5 * a;
    for (int i = 0; i < n_lights; ++i) {
        vec3 l = lights[i].xyz;
        float nl = dot(n, l);
        if (nl <= 0.0) continue;
        direct += lights[i].w * nl;
        if (!glossy) continue;  // diffuse surfaces (the walls: most pixels) skip the lobe
        vec3 h = normalize(l + v);
        float nh = max(dot(n, h), 0.0), vh = max(dot(v, h), 0.0);
        float d = nh * nh * (a2 - 1.0) + 1.0;
        float D = a2 / (PI * d * d);
        float G = nv / (nv * (1.0 - k) + k) * nl / (nl * (1.0 - k) + k);
        vec3 F = F0 + (1.0 - F0) * pow5(1.0 - vh);
        spec += lights[i].w * PI * D * G * F / (4.0 * nv);  // (n.l) cancels
    }
    vec3 c = exposure * ((1.0 - metal) * albedo * (ambient + (1.0 - ambient) * min(direct, 1.0))
                         + (1.0 - ambient) * spec);
    if (refl > 0.0 && use_env > 0.0) {
        vec3 Fr = F0 + (max(vec3(1.0 - a), F0) - F0) * pow5(1.0 - nv);
        vec3 e = textureLod(env, reflect(-v, n), env_lod * sqrt(a)).rgb;
        c += refl * Fr * e * e;
    }
    color = vec4(sqrt(clamp(c, 0.0, 1.0)), 1.0);
    zdepth = v_z;
}
""".replace("MAX_LIGHTS", str(MAX_LIGHTS))

# Cube face i (GL_TEXTURE_CUBE_MAP_POSITIVE_X + i: +X, -X, +Y, -Y, +Z, -Z) seen by a camera
# whose x / y / z axes (OpenCV: right, down, forward) are the face's s, t and major axes
# (the GL spec's cube map table), so the top-down readback is the face's t = 0 row first.
# These frames are mirrored (det -1): the pass swaps the front-face winding.
_FACE_AXES = np.array([
    [[0, 0, -1], [0, -1, 0], [1, 0, 0]],
    [[0, 0, 1], [0, -1, 0], [-1, 0, 0]],
    [[1, 0, 0], [0, 0, 1], [0, 1, 0]],
    [[1, 0, 0], [0, 0, -1], [0, -1, 0]],
    [[1, 0, 0], [0, -1, 0], [0, 0, 1]],
    [[-1, 0, 0], [0, -1, 0], [0, 0, -1]],
], dtype=np.float64)  # (face, camera axis x/y/z, world xyz) = R_cam_world rows


def face_views(origin: np.ndarray) -> np.ndarray:
    """``(6, 4, 4) float64`` T_cam_world of the six cube faces seen from ``origin`` (3,)."""
    T = np.zeros((6, 4, 4))
    T[:, :3, :3] = _FACE_AXES
    T[:, :3, 3] = -_FACE_AXES @ np.asarray(origin, np.float64)
    T[:, 3, 3] = 1.0
    return T


def face_intrinsics(size: int) -> np.ndarray:
    """K of a cube face: 90 degrees, pixel centres at ``(2 i + 1) / size - 1`` of the face."""
    f, c = size / 2.0, size / 2.0 - 0.5
    return np.array([[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]])


class MaterialProgram:
    """The compiled material program and its uniform locations (one per GL context)."""

    NAMES = ("PV", "zrow", "tex", "env", "lights", "n_lights", "ambient", "exposure", "eye",
             "use_env", "env_lod", "material", "placement", "object_id")

    def __init__(self, gl):
        self.program = compile_program(gl, VERTEX, FRAGMENT, validate=False)
        self.loc = {n: gl.glGetUniformLocation(self.program, n.encode()) for n in self.NAMES}
        gl.glUseProgram(self.program)
        gl.glUniform1i(self.loc["tex"], 0)
        gl.glUniform1i(self.loc["env"], 1)  # a 2D and a cube sampler may not share a unit
        validate_program(gl, self.program)

    def set_scene(self, gl, shading) -> None:
        """Per-scene uniforms from a ``world.materials.SceneShading`` (program in use)."""
        k = len(shading.light_shares)
        if k > MAX_LIGHTS:
            raise ValueError(f"the material shader takes at most {MAX_LIGHTS} lights, got {k}")
        lights = np.zeros((MAX_LIGHTS, 4), np.float32)
        lights[:k, :3] = shading.light_dirs
        lights[:k, 3] = shading.light_shares
        gl.glUniform4fv(self.loc["lights"], MAX_LIGHTS, lights.ctypes.data)
        gl.glUniform1i(self.loc["n_lights"], k)
        gl.glUniform1f(self.loc["ambient"], shading.ambient)
        gl.glUniform1f(self.loc["exposure"], shading.exposure)
        gl.glUniform1f(self.loc["env_lod"], float(np.log2(max(shading.env_size, 1))))
        gl.glUniform1f(self.loc["use_env"], 1.0 if shading.env_size else 0.0)

    def set_view(self, gl, PV: np.ndarray, zrow: np.ndarray, T_cam_world: np.ndarray) -> None:
        """Per-frame uniforms: ``PV`` (4, 4) float32, ``zrow`` (4,) float32; the eye is the
        camera centre of ``T_cam_world`` (4, 4) float64 (rotation or mirrored rotation)."""
        R, t = T_cam_world[:3, :3], T_cam_world[:3, 3]
        eye = np.zeros(4, np.float32)
        eye[:3] = -R.T @ t
        gl.glUniformMatrix4fv(self.loc["PV"], 1, A.GL_TRUE, PV.ctypes.data)
        gl.glUniform4fv(self.loc["zrow"], 1, zrow.ctypes.data)
        gl.glUniform4fv(self.loc["eye"], 1, eye.ctypes.data)


def mip_chain(faces: np.ndarray) -> list[np.ndarray]:
    """``faces (6, S, S, 3) uint8`` -> every mipmap level down to ``(6, 1, 1, 3)``: each texel
    the rounded mean of the 2x2 texels above it (integer arithmetic: the same bytes on every
    machine, and no per-process JIT of the driver's mipmap blit)."""
    levels = [np.ascontiguousarray(faces)]
    while levels[-1].shape[1] > 1:
        x = levels[-1].astype(np.uint16)
        s = x[:, 0::2, 0::2] + x[:, 1::2, 0::2] + x[:, 0::2, 1::2] + x[:, 1::2, 1::2]
        levels.append(((s + 2) // 4).astype(np.uint8))
    return levels


def upload_cube_map(gl, faces: np.ndarray) -> int:
    """``faces (6, S, S, 3) uint8`` (rows t = 0 first, S a power of two) -> a mipmapped cube
    map texture name (:func:`mip_chain`), bound to texture unit 1 (unit 0 is left active)."""
    tex = gl.gen(gl.glGenTextures, 1)[0]
    gl.glActiveTexture(A.GL_TEXTURE1)
    gl.glBindTexture(A.GL_TEXTURE_CUBE_MAP, tex)
    for level, data in enumerate(mip_chain(faces)):
        size = data.shape[1]
        for i in range(6):
            gl.glTexImage2D(A.GL_TEXTURE_CUBE_MAP_POSITIVE_X + i, level, A.GL_RGB, size, size, 0,
                            A.GL_RGB, A.GL_UNSIGNED_BYTE, data[i].ctypes.data)
    for name, value in ((A.GL_TEXTURE_MAG_FILTER, A.GL_LINEAR),
                        (A.GL_TEXTURE_MIN_FILTER, A.GL_LINEAR_MIPMAP_LINEAR),
                        (A.GL_TEXTURE_WRAP_S, A.GL_CLAMP_TO_EDGE),
                        (A.GL_TEXTURE_WRAP_T, A.GL_CLAMP_TO_EDGE)):
        gl.glTexParameteri(A.GL_TEXTURE_CUBE_MAP, name, value)
    gl.glActiveTexture(A.GL_TEXTURE0)
    return int(tex)
