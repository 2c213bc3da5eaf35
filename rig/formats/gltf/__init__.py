"""glTF 2.0 (.glb and .gltf) characters: skins, skinned meshes, materials and animations.

Loading works on the JSON as parsed (`rig.fileio.parse_json`), every value checked where it
is read, so a broken file raises one `FormatError` naming the file, the key and the value;
trimesh is not used (it drops skins), pygltflib only for writing. Node transforms and the
hierarchy are handled in arrays, in loops linear in the node count and never recursive.
Files are trusted only as far as their own folder, and every allocation a length field drives
is bounded by bytes that exist.

The modules, in the order a load runs them:

    container   GLB chunks, buffers, URIs confined to the model's folder, bounded reads
    document    GltfDocument: the parsed JSON and its checked reads of values
    accessors   typed, strided, normalized and sparse reads out of buffer views
    nodes       the node hierarchy and transforms in arrays; which nodes become joints
    materials   base colour, textures (decoded once, size-checked), KHR_texture_transform
    meshes      primitives as SkinnedMeshes: triangles, attributes, influences, COLOR_0,
                morph targets
    animations  channels of the joints, key times checked, root channels re-expressed
    load        load_gltf / load_gltf_bytes: the Character from all of the above
    write       save_gltf (pygltflib)
    morph_write the morph targets save_gltf writes, and the keys of its weights channel
"""

from rig.formats.gltf.container import parse_document, read_document
from rig.formats.gltf.document import GltfDocument
from rig.formats.gltf.load import load_gltf, load_gltf_bytes
from rig.formats.gltf.meshes import vertex_normals
from rig.formats.gltf.write import save_gltf

__all__ = [
    "GltfDocument",
    "load_gltf",
    "load_gltf_bytes",
    "parse_document",
    "read_document",
    "save_gltf",
    "vertex_normals",
]
