"""The material program's scenes on the GPU: cached mesh templates and per-scene draw lists.

Works on the current context (``gl``: :class:`.api.GLFunctions`) for
:mod:`stillbox_gen.gl.context`. A scene arrives as ``world.instances.SceneDraws``: templates
shared between scenes (every key but ``("scene", ...)``: the kinds', the walls') are uploaded
once per context and kept; a scene's own (``("scene", ...)``: a primitive without a template)
are uploaded with it and freed with it. A draw
list item is ``(texture name, vao, byte offset, index count, object address, material
address, object id)``; the addresses point into two arrays the :class:`SceneBuffers` keeps
alive, so a frame passes them to ``glUniform4fv`` without building ctypes objects.
"""

from __future__ import annotations

import numpy as np

from ..world.mesh_templates import COLUMNS, MeshTemplate
from . import api as A


def upload_template(gl, template: MeshTemplate) -> tuple[int, int, int]:
    """A template's vertices and faces in a new VAO; returns ``(vao, vbo, ebo)``. Only the
    columns that are not all zero are stored (attribute locations 0..7 in :data:`COLUMNS`
    order, float32, interleaved); the others stay disabled and read the generic attribute
    value, 0 (GL's default, never changed here): a sphere fetches 8 floats a vertex, not 20
    (vertex fetch is a large share of a 64 px frame on llvmpipe)."""
    used, o = [], 0
    for loc, (_, size) in enumerate(COLUMNS):
        if np.any(template.vertices[:, o:o + size]):
            used.append((loc, o, size))
        o += size
    data = np.ascontiguousarray(
        np.concatenate([template.vertices[:, a:a + n] for _, a, n in used], 1), np.float32)
    faces = np.ascontiguousarray(template.faces, np.uint32)
    vao = gl.gen(gl.glGenVertexArrays, 1)[0]
    gl.glBindVertexArray(vao)
    vbo, ebo = gl.gen(gl.glGenBuffers, 2)
    gl.glBindBuffer(A.GL_ARRAY_BUFFER, vbo)
    gl.glBufferData(A.GL_ARRAY_BUFFER, data.nbytes, data.ctypes.data, A.GL_STATIC_DRAW)
    offset, stride = 0, 4 * data.shape[1]
    for loc, _, size in used:
        gl.glEnableVertexAttribArray(loc)
        gl.glVertexAttribPointer(loc, size, A.GL_FLOAT, A.GL_FALSE, stride, offset)
        offset += 4 * size
    gl.glBindBuffer(A.GL_ELEMENT_ARRAY_BUFFER, ebo)
    gl.glBufferData(A.GL_ELEMENT_ARRAY_BUFFER, faces.nbytes, faces.ctypes.data, A.GL_STATIC_DRAW)
    gl.glBindVertexArray(0)
    return int(vao), int(vbo), int(ebo)


class SceneBuffers:
    """GPU side of one ``SceneDraws``: ``items`` (the scene's draws) and ``env_items`` (what the
    cube map shows; the same list when the scene shows itself), each item as described above.
    ``shared``: the context's template cache (key -> (vao, vbo, ebo)), filled as needed;
    ``texture``: ``id -> GL texture name`` (uploads on first use)."""

    def __init__(self, gl, scene, shared: dict, texture):
        self.own: list[tuple[int, int, int]] = []  # this scene's (vao, vbo, ebo), freed with it
        vaos: dict = {}
        for key, tpl in scene.templates.items():
            if key[0] == "scene":
                vaos[key] = upload_template(gl, tpl)
                self.own.append(vaos[key])
            else:
                if key not in shared:
                    shared[key] = upload_template(gl, tpl)
                vaos[key] = shared[key]
        env = scene.environment
        draws = list(scene.draws) + (list(env) if env is not None else [])
        # One array each for the per-draw uniforms: a draw's address is base + i * row size.
        self._objects = np.ascontiguousarray([d.object for d in draws], np.float32)
        self._materials = np.ascontiguousarray([d.material for d in draws], np.float32)
        ob, mb = self._objects.ctypes.data, self._materials.ctypes.data
        items = [(texture(d.texture), vaos[d.template][0], 12 * d.first, 3 * d.count,
                  ob + 128 * i, mb + 32 * i, int(d.object_id)) for i, d in enumerate(draws)]
        n = len(scene.draws)
        self.items = items[:n]
        self.env_items = items[n:] if env is not None else self.items

    def free(self, gl) -> None:
        if self.own:
            gl.delete(gl.glDeleteVertexArrays, [o[0] for o in self.own])
            gl.delete(gl.glDeleteBuffers, [b for o in self.own for b in o[1:]])
        self.own = []


def draw_items(gl, loc: dict, items) -> None:
    """Draw ``items`` with the material program in use (``loc``: its uniform locations)."""
    bind_texture, bind_vao, draw = gl.glBindTexture, gl.glBindVertexArray, gl.glDrawElements
    set4, set1 = gl.glUniform4fv, gl.glUniform1i
    lo, lm, li = loc["placement"], loc["material"], loc["object_id"]
    tex_bound = vao_bound = id_bound = None
    for tex, vao, offset, count, obj, mat, oid in items:
        if tex != tex_bound:
            bind_texture(A.GL_TEXTURE_2D, tex)
            tex_bound = tex
        if vao != vao_bound:
            bind_vao(vao)
            vao_bound = vao
        if oid != id_bound and li >= 0:  # -1: no fragment stage reads the id
            set1(li, oid)
            id_bound = oid
        set4(lo, 8, obj)
        set4(lm, 2, mat)
        draw(A.GL_TRIANGLES, count, A.GL_UNSIGNED_INT, offset)
