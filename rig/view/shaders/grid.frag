// A soft round contact shadow (the floor grid itself is line geometry: cheap on llvmpipe).
in vec2 v_offset;
out vec4 f_color;

void main() {
    float r = length(v_offset);
    if (r >= 1.0) discard;  // the quad's corners: nothing to blend
    f_color = vec4(0.0, 0.0, 0.0, 0.55 * (1.0 - smoothstep(0.2, 1.0, r)));
}
