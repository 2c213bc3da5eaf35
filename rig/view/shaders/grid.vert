// The contact shadow: a floor quad under the character's root.
uniform mat4 u_view_projection;
uniform vec3 u_center;      // character root projected onto the floor (model space)
uniform float u_radius;     // metres
in vec2 in_corner;          // (-1..1, -1..1)
out vec2 v_offset;

void main() {
    v_offset = in_corner;
    vec3 p = u_center + vec3(in_corner.x * u_radius, 0.0, in_corner.y * u_radius);
    gl_Position = u_view_projection * vec4(p, 1.0);
}
