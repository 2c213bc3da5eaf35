// The weight heat map (rig.view.paint_view): the skin as the transform-feedback pass skinned it
// this frame (the same buffer mesh.vert draws) with one bone's weight per vertex.
uniform mat4 u_view_projection;
in vec3 in_position;  // skinned, model space (metres)
in vec3 in_normal;    // skinned, unit
in float in_weight;   // the selected bone's weight, 0..1
out vec3 v_normal;
out float v_weight;

void main() {
    v_normal = in_normal;
    v_weight = in_weight;
    gl_Position = u_view_projection * vec4(in_position, 1.0);
    // Drawn over the shaded skin at the same depth: a small bias towards the camera wins the
    // depth test without z-fighting (the two programs need not round alike).
    gl_Position.z -= 1e-4 * gl_Position.w;
}
