// Transform feedback: the skinned positions and normals, written to a buffer (no rasterising).
out vec3 out_position;
out vec3 out_normal;

void main() {
    skin(out_position, out_normal);
}
