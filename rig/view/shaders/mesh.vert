// The character mesh, drawn from vertices the transform-feedback pass (feedback.vert) has
// already skinned this frame: each vertex is skinned exactly once, whereas an indexed draw on
// llvmpipe shades a vertex again in every 1024-index segment that uses it.
uniform mat4 u_view_projection;
in vec3 in_position;  // skinned, model space (metres)
in vec3 in_normal;    // skinned, unit
in vec2 in_uv;
in vec4 in_color;     // linear RGBA vertex colour (glTF COLOR_0; white without one)
out vec3 v_position;
out vec3 v_normal;
out vec2 v_uv;
out vec4 v_color;

void main() {
    v_position = in_position;
    v_normal = in_normal;
    v_uv = in_uv;
    v_color = in_color;
    gl_Position = u_view_projection * vec4(in_position, 1.0);
}
