// Screen-space HUD quads in pixels, origin at the top left.
uniform vec2 u_viewport;
in vec2 in_position;
in vec2 in_uv;
in vec4 in_color;
out vec2 v_uv;
out vec4 v_color;

void main() {
    v_uv = in_uv;
    v_color = in_color;
    vec2 ndc = vec2(in_position.x / u_viewport.x * 2.0 - 1.0, 1.0 - in_position.y / u_viewport.y * 2.0);
    gl_Position = vec4(ndc, 0.0, 1.0);
}
