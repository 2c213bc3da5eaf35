// Heat map of a weight: blue 0, cyan 0.25, green 0.5, yellow 0.75, red 1 (the rigging tools'
// convention), lit by the key light enough to read the shape.
uniform vec3 u_key_direction;  // towards the light, unit
in vec3 v_normal;
in float v_weight;
out vec4 f_color;

vec3 heat(float w) {
    float x = 4.0 * clamp(w, 0.0, 1.0);
    return clamp(vec3(x - 2.0, 2.0 - abs(x - 2.0), 2.0 - x), 0.0, 1.0);
}

void main() {
    vec3 n = normalize(v_normal);
    if (!gl_FrontFacing) n = -n;
    float light = 0.6 + 0.4 * max(dot(n, u_key_direction), 0.0);
    f_color = vec4(heat(v_weight) * light, 1.0);
}
