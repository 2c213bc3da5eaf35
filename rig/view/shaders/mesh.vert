// Skinned, lit character mesh. Prefixed with the version line and skinning.glsl.
uniform mat4 u_view_projection;
in vec2 in_uv;
out vec3 v_position;
out vec3 v_normal;
out vec2 v_uv;

void main() {
    vec3 position;
    vec3 normal;
    skin(position, normal);
    v_position = position;
    v_normal = normal;
    v_uv = in_uv;
    gl_Position = u_view_projection * vec4(position, 1.0);
}
