// Morph targets before skinning (transform feedback, one invocation per vertex; no rasterising):
// position = base + sum_m w_m * delta_m, normal = normalize(base + sum_m w_m * delta_m), as
// glTF 2.0 specifies and rig.morphs computes on the CPU. rig.view.morph_pass defines before this
// text SLOTS (min(M, 8) of the mesh's M targets per run) and HAS_NORMAL_DELTAS (0 or 1).
// The deltas are texels of two RGBA32F textures: target m of vertex v (gl_VertexID: the pass
// draws the V vertices in order) at column v % u_width, row v / u_width + m * u_rows (each
// target a block of u_rows rows), so a vertex finds its column and row once, not per target.
// u_targets lists the targets with a non-zero weight and u_weights their weights, SLOTS of
// them (unused slots: weight 0). A loop of constant length: llvmpipe runs a texelFetch inside
// a loop of uniform length four to five times slower than this unrolled one.

in vec3 in_position;
in vec3 in_normal;

uniform sampler2D u_position_deltas;
#if HAS_NORMAL_DELTAS
uniform sampler2D u_normal_deltas;
#endif
uniform int u_width;
uniform int u_rows;
uniform int u_targets[SLOTS];
uniform float u_weights[SLOTS];

out vec3 out_position;
out vec3 out_normal;

void main() {
    vec3 position = in_position;
    vec3 normal = in_normal;
    ivec2 at = ivec2(gl_VertexID % u_width, gl_VertexID / u_width);
    for (int k = 0; k < SLOTS; ++k) {
        ivec2 texel = ivec2(at.x, at.y + u_targets[k] * u_rows);
        float w = u_weights[k];
        position += w * texelFetch(u_position_deltas, texel, 0).xyz;
#if HAS_NORMAL_DELTAS
        normal += w * texelFetch(u_normal_deltas, texel, 0).xyz;
#endif
    }
    float length2 = dot(normal, normal);
    out_position = position;
    out_normal = length2 > 1e-30 ? normal * inversesqrt(length2) : in_normal;
}
