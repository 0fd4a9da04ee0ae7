"""The id/normal pass of :mod:`stillbox_gen.gl.context`: instance ids and camera-frame normals.

A second draw of the scene's geometry (``world.label_mesh.InstanceMesh``: one buffer, one draw)
into its own single-sample framebuffer, with a program that only writes labels, so the
RGB/depth pass (its shaders, buffers and bytes) is untouched, and a run without the extra
outputs never compiles it. The triangles, the view-projection matrix and the depth test are
the RGB/depth pass's, so each pixel shows the surface whose colour and depth were written.

- instance ids: a ``flat`` integer per vertex (a vertex belongs to one surface) written to an
  R16UI attachment cleared to ``NO_HIT``: no interpolation, no blending, no antialiasing, so
  no id bleeds into a neighbour;
- normals: the interpolated vertex normal, rotated into the OpenCV camera frame
  (``R_cam_world``) and renormalised per fragment, flipped on a back face so it always points
  to the side the camera sees, written to an RGBA32F attachment cleared to 0 (= nothing hit).
  Flat faces (cubes, walls, caps) have one normal per face: exact to float32 rounding.
"""

from __future__ import annotations

import numpy as np

from . import api as A
from .objects import compile_program, create_framebuffer

VERTEX = """
#version 330 core
layout(location = 0) in vec3 position;   // world frame, metres
layout(location = 1) in vec3 normal;     // world frame, unit
layout(location = 2) in float instance;  // an integer (exact in float32)
uniform mat4 PV;                         // the RGB/depth pass's: same rasterisation
uniform mat4 R;                          // R_cam_world (OpenCV camera), upper-left 3x3
out vec3 v_nrm;
flat out uint v_id;
void main() {
    gl_Position = PV * vec4(position, 1.0);
    v_nrm = (R * vec4(normal, 0.0)).xyz;
    v_id = uint(instance + 0.5);
}
"""

FRAGMENT = """
#version 330 core
in vec3 v_nrm;
flat in uint v_id;
layout(location = 0) out vec4 normal;
layout(location = 1) out uint instance;
void main() {
    vec3 n = normalize(v_nrm);
    normal = vec4(gl_FrontFacing ? n : -n, 0.0);
    instance = v_id;
}
"""


class LabelPass:
    """The compiled program, its framebuffers (one per size) and the current scene's buffer."""

    def __init__(self, gl, no_hit: int):
        self.program = compile_program(gl, VERTEX, FRAGMENT, validate=False)
        self.loc = {n: gl.glGetUniformLocation(self.program, n.encode()) for n in ("PV", "R")}
        self.fbos: dict[tuple[int, int], tuple[int, list[int]]] = {}
        self.scene_ref = None  # strong ref: the mesh's id cannot be reused while cached
        self.buffers: tuple[int, int, int, int] | None = None  # vao, vbo, ebo, index count
        self.clear_id = np.array([no_hit, 0, 0, 0], np.uint32)
        self.zero4 = np.zeros(4, np.float32)
        self.one = np.ones(1, np.float32)

    def render(self, gl, mesh, PV: np.ndarray, R_cam_world: np.ndarray, width: int,
               height: int, normals: np.ndarray, ids: np.ndarray) -> None:
        """Draw ``mesh`` (an ``InstanceMesh``) with ``PV (4, 4) float32`` (rows flipped as in
        the RGB/depth pass) and read back into ``normals (H, W, 3) float32`` and ``ids (H, W)
        uint16`` (C-contiguous). Leaves this program, framebuffer and vertex array bound."""
        if mesh is not self.scene_ref:
            self._upload(gl, mesh)
        self._bind_fbo(gl, width, height)
        gl.glUseProgram(self.program)
        R = np.eye(4, dtype=np.float32)
        R[:3, :3] = R_cam_world
        gl.glUniformMatrix4fv(self.loc["PV"], 1, A.GL_TRUE, PV.ctypes.data)
        gl.glUniformMatrix4fv(self.loc["R"], 1, A.GL_TRUE, R.ctypes.data)
        gl.glClearBufferfv(A.GL_COLOR, 0, self.zero4.ctypes.data)
        gl.glClearBufferuiv(A.GL_COLOR, 1, self.clear_id.ctypes.data)
        gl.glClearBufferfv(A.GL_DEPTH, 0, self.one.ctypes.data)
        vao, _, _, count = self.buffers
        gl.glBindVertexArray(vao)
        gl.glDrawElements(A.GL_TRIANGLES, count, A.GL_UNSIGNED_INT, None)
        assert normals.flags.c_contiguous and ids.flags.c_contiguous
        gl.glReadBuffer(A.GL_COLOR_ATTACHMENT0)
        gl.glReadPixels(0, 0, width, height, A.GL_RGB, A.GL_FLOAT, normals.ctypes.data)
        gl.glReadBuffer(A.GL_COLOR_ATTACHMENT1)
        gl.glReadPixels(0, 0, width, height, A.GL_RED_INTEGER, A.GL_UNSIGNED_SHORT,
                        ids.ctypes.data)

    def _upload(self, gl, mesh) -> None:
        self._free_scene(gl)
        data = np.ascontiguousarray(np.hstack([mesh.positions, mesh.normals, mesh.ids[:, None]]),
                                    dtype=np.float32)
        faces = np.ascontiguousarray(mesh.faces, dtype=np.uint32)
        vao = gl.gen(gl.glGenVertexArrays, 1)[0]
        gl.glBindVertexArray(vao)
        vbo, ebo = gl.gen(gl.glGenBuffers, 2)
        gl.glBindBuffer(A.GL_ARRAY_BUFFER, vbo)
        gl.glBufferData(A.GL_ARRAY_BUFFER, data.nbytes, data.ctypes.data, A.GL_STATIC_DRAW)
        for loc, size, offset in ((0, 3, 0), (1, 3, 12), (2, 1, 24)):
            gl.glEnableVertexAttribArray(loc)
            gl.glVertexAttribPointer(loc, size, A.GL_FLOAT, A.GL_FALSE, 28, offset)
        gl.glBindBuffer(A.GL_ELEMENT_ARRAY_BUFFER, ebo)
        gl.glBufferData(A.GL_ELEMENT_ARRAY_BUFFER, faces.nbytes, faces.ctypes.data,
                        A.GL_STATIC_DRAW)
        gl.glBindVertexArray(0)
        self.buffers = (int(vao), int(vbo), int(ebo), int(faces.size))
        self.scene_ref = mesh

    def _bind_fbo(self, gl, width: int, height: int) -> None:
        key = (width, height)
        if key not in self.fbos:
            self.fbos[key] = create_framebuffer(gl, width, height,
                                                (A.GL_RGBA32F, A.GL_R16UI), "label framebuffer")
        gl.glBindFramebuffer(A.GL_FRAMEBUFFER, self.fbos[key][0])
        gl.glViewport(0, 0, width, height)

    def _free_scene(self, gl) -> None:
        if self.buffers is not None:
            gl.delete(gl.glDeleteVertexArrays, [self.buffers[0]])
            gl.delete(gl.glDeleteBuffers, list(self.buffers[1:3]))
        self.buffers, self.scene_ref = None, None

    def close(self, gl) -> None:
        """Free every GL object of the pass (the context is current)."""
        self._free_scene(gl)
        for fbo, rbs in self.fbos.values():
            gl.delete(gl.glDeleteFramebuffers, [fbo])
            gl.delete(gl.glDeleteRenderbuffers, rbs)
        self.fbos.clear()
        gl.glDeleteProgram(self.program)
