"""An OpenGL peer of the reference renderer for ``kirikomi bench render``: the same view drawn as a fragment
shader with moderngl on Mesa's llvmpipe (headless EGL, CPU), to compare with side by side.

Optional: ``pip install -e '.[gl]'`` (moderngl) and Mesa's EGL (Debian: libegl1, libgl1-mesa-dri). The band,
the ray-sphere hit and the edge's slab coverage are not written again in GLSL: :func:`glsl_function` translates
the very Python functions the renderer runs (``highlight.band_offset_and_half_width``,
``buffers.sphere_hit_point``, ``effects.slab_fraction``) into GLSL. What the peer does differently: the edge's
screen derivative is GLSL's ``fwidth`` (2x2 quads, where the renderer takes one-sided neighbour differences),
only the first hair mask is bound, and base colour textures are not drawn. It is a yardstick, not a renderer.
"""

from __future__ import annotations

import ast
import inspect
import math
import textwrap

import numpy as np

from ..errors import DependencyError

_CALLS = {"minimum": "min", "maximum": "max", "fmax": "max", "sqrt": "sqrt", "abs": "abs"}
_OPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/"}
_COMPARE = {ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">="}


def _expr(node) -> str:
    if isinstance(node, ast.BinOp) and type(node.op) in _OPS:
        return f"({_expr(node.left)} {_OPS[type(node.op)]} {_expr(node.right)})"
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.BitAnd):  # flags are 0/1 floats
        return f"({_expr(node.left)} * {_expr(node.right)})"
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        return f"(-{_expr(node.operand)})"
    if isinstance(node, ast.Compare) and len(node.ops) == 1 and type(node.ops[0]) in _COMPARE:
        return f"float({_expr(node.left)} {_COMPARE[type(node.ops[0])]} {_expr(node.comparators[0])})"
    if isinstance(node, ast.Call):
        name = node.func.attr if isinstance(node.func, ast.Attribute) else node.func.id
        return f"{_CALLS[name]}({', '.join(_expr(a) for a in node.args)})"
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Constant) and isinstance(node.value, int | float):
        return repr(float(node.value))
    raise ValueError(f"cannot translate {ast.dump(node)} to GLSL")


def glsl_function(func, name: str | None = None) -> str:
    """GLSL source of a per-element Python function written with arithmetic, comparisons used as 0/1
    flags and numpy's min/max/sqrt/abs: float arguments, the returned values as ``out float`` parameters."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(func))).body[0]
    args = [a.arg for a in tree.args.args]
    body, outs = [], []
    for stmt in tree.body:
        if isinstance(stmt, ast.Expr):  # the docstring
            continue
        if isinstance(stmt, ast.Assign):
            targets = stmt.targets[0].elts if isinstance(stmt.targets[0], ast.Tuple) else [stmt.targets[0]]
            values = stmt.value.elts if isinstance(stmt.value, ast.Tuple) else [stmt.value]
            for t, v in zip(targets, values, strict=True):
                body.append(f"    float {t.id} = {_expr(v)};")
        elif isinstance(stmt, ast.Return):
            values = stmt.value.elts if isinstance(stmt.value, ast.Tuple) else [stmt.value]
            for k, v in enumerate(values):
                outs.append(f"out_{k}")
                body.append(f"    out_{k} = {_expr(v)};")
        else:
            raise ValueError(f"cannot translate {ast.dump(stmt)} to GLSL")
    params = ", ".join([f"float {a}" for a in args] + [f"out float {o}" for o in outs])
    return f"void {name or tree.name}({params}) {{\n" + "\n".join(body) + "\n}\n"


def gl_available() -> str:
    """'' when the GL peer can run, else why not (a line for the bench table)."""
    try:
        import moderngl  # noqa: F401
    except ImportError:
        return "GL peer skipped: moderngl is not installed (pip install -e '.[gl]')"
    try:
        _context()
    except Exception as exc:  # noqa: BLE001 - any EGL/driver failure only skips the peer
        return f"GL peer skipped: no headless EGL context ({exc})"
    return ""


_CONTEXT: list = []


def _context():
    if not _CONTEXT:
        import moderngl

        _CONTEXT.append(moderngl.create_context(standalone=True, backend="egl"))
    return _CONTEXT[0]


_VERTEX = """
#version 330
uniform mat4 view_projection;
in vec3 position; in vec3 normal; in vec2 mask_uv; in vec4 part;  // part: rgb, is_hair
out vec3 v_position; out vec3 v_normal; out vec2 v_uv; out vec4 v_part;
void main() {
    v_position = position; v_normal = normal; v_uv = mask_uv; v_part = part;
    gl_Position = view_projection * vec4(position, 1.0);
}
"""

_FRAGMENT = """
#version 330
uniform vec3 eye; uniform vec3 forward; uniform vec3 light;
uniform vec3 o; uniform float c; uniform vec3 A; uniform vec3 F;
uniform float centre; uniform float m_plus_cut; uniform float half_max;
uniform vec3 band_color; uniform float opacity; uniform int use_mask; uniform sampler2D mask;
in vec3 v_position; in vec3 v_normal; in vec2 v_uv; in vec4 v_part;
out vec4 color;
%(functions)s
void main() {
    vec3 d = normalize(v_position - eye);
    vec3 n = normalize(v_normal);
    if (dot(n, d) > 0.0) n = -n;
    float tone = dot(light, n) > 0.1 ? 1.0 : 0.62;
    float rim = pow(clamp(1.0 + dot(forward, n), 0.0, 1.0), 4.0) * 0.12;
    vec3 base = v_part.rgb * tone + rim;
    float cover = 0.0;
    if (v_part.a > 0.5) {
        float hit, nx, ny, nz, x, hw, value;
        sphere_hit_point(o.x, o.y, o.z, c, d.x, d.y, d.z, hit, nx, ny, nz);
        band_offset_and_half_width(nx, ny, nz, A.x, A.y, A.z, F.x, F.y, F.z, centre, m_plus_cut, half_max, x, hw);
        slab_fraction(x, fwidth(x), hw, value);
        cover = hit * value;
        if (use_mask == 1) cover *= texture(mask, v_uv).r;
    }
    color = vec4(base + (band_color - base) * cover * opacity, 1.0);
}
"""


class GLPeer:
    """The scene's triangles in a vertex buffer and the composite as one fragment shader.

    Args:
        scene: a :class:`~.scene.RenderScene` (head-relative geometry).
        setup: its highlight setup.
    """

    def __init__(self, scene, setup):
        try:
            import moderngl
        except ImportError as exc:
            raise DependencyError("the GL peer needs moderngl: pip install -e '.[gl]'") from exc
        from ..highlight import band_offset_and_half_width
        from .buffers import sphere_hit_point
        from .effects import slab_fraction

        self.ctx = _context()
        functions = "".join(glsl_function(f) for f in (band_offset_and_half_width, sphere_hit_point, slab_fraction))
        self.program = self.ctx.program(vertex_shader=_VERTEX, fragment_shader=_FRAGMENT % {"functions": functions})
        corners = scene.faces.reshape(-1)
        part = scene.face_part.repeat(3)
        data = np.concatenate([scene.vertices[corners], scene.normals_t.T[corners], scene.mask_uvs_t.T[corners],
                               scene.part_color[part], scene.part_is_hair[part, None].astype(np.float32)], axis=1)
        self.vbo = self.ctx.buffer(np.ascontiguousarray(data, dtype=np.float32).tobytes())
        self.vao = self.ctx.vertex_array(self.program, [(self.vbo, "3f 3f 2f 4f", "position", "normal", "mask_uv",
                                                         "part")])
        self.scene, self.setup = scene, setup
        mask = next((m for m in scene.masks if m is not None), None)
        self.mask = None
        if mask is not None:
            self.mask = self.ctx.texture(mask.shape[::-1], 1, np.ascontiguousarray(mask, np.float32).tobytes(),
                                         dtype="f4")
            self.mask.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self._targets: dict = {}

    def render(self, camera, size: int) -> np.ndarray:
        """The view at ``size`` x ``size``: (3, H, W) float32 linear RGB, read back into memory."""
        import moderngl

        from ..highlight import view_terms_for
        from .effects import BaseShading
        from .renderer import BACKGROUND

        if size not in self._targets:
            color = self.ctx.renderbuffer((size, size), 4, dtype="f4")
            depth = self.ctx.depth_renderbuffer((size, size))
            self._targets[size] = self.ctx.framebuffer([color], depth)
        fbo = self._targets[size]
        fbo.use()
        self.ctx.enable(moderngl.DEPTH_TEST)
        fbo.clear(*BACKGROUND, 1.0, depth=1.0)
        setup, p = self.setup, self.program
        eye = camera.eye - self.scene.offset
        f, r, u = camera.forward, camera.right, camera.true_up
        lo, hi = self.scene.vertices.min(axis=0), self.scene.vertices.max(axis=0)
        far = float(np.linalg.norm(np.maximum(np.abs(lo - eye), np.abs(hi - eye)))) * 2 + 1e-6
        near = far * 1e-4
        view = np.eye(4)
        view[0, :3], view[1, :3], view[2, :3] = r, u, -f
        view[:3, 3] = -view[:3, :3] @ eye
        t = math.tan(math.radians(camera.fov_y) / 2)
        proj = np.zeros((4, 4))
        proj[0, 0], proj[1, 1] = 1 / t, 1 / t
        proj[2, 2], proj[2, 3], proj[3, 2] = -(far + near) / (far - near), -2 * far * near / (far - near), -1
        p["view_projection"].write((proj @ view).T.astype("f4").tobytes())
        terms = view_terms_for(setup, camera)
        o = eye / setup.sphere.radius
        values = {"eye": eye, "forward": f, "light": BaseShading.light(camera), "o": o, "c": float(o @ o - 1),
                  "A": setup.frame.up, "F": terms.cut_direction, "centre": terms.f,
                  "m_plus_cut": terms.m + setup.params.cut, "half_max": setup.params.width * 0.5,
                  "band_color": setup.params.color, "opacity": setup.params.opacity}
        for k, v in values.items():
            p[k].value = tuple(float(x) for x in v) if np.ndim(v) else float(v)
        p["use_mask"].value = int(self.mask is not None and "mask" in setup.params.effects)
        if self.mask is not None:
            self.mask.use(0)
            p["mask"].value = 0
        self.vao.render(moderngl.TRIANGLES)
        pixels = np.frombuffer(fbo.read(components=4, dtype="f4"), dtype=np.float32).reshape(size, size, 4)
        # GL's rows start at the bottom
        return np.ascontiguousarray(np.moveaxis(pixels[::-1, :, :3], -1, 0))
