"""Character and motion files: glTF, BVH, plain meshes, retargeting, the default character."""
