"""A motion library: clips indexed on one reference skeleton, the pose distance of Kovar et al.
(2002), motion graphs with synthesis, and retrieval by performed motion.

    features.py          per-frame features: positions in the root's heading frame,
                         velocities, clips retargeted onto the reference skeleton
    index.py             the on-disk library (a folder: manifest.json + clips/*.npz):
                         `build_library` (incremental), `load_library` -> MotionLibrary
    distance.py          the point-cloud distance over a window with the closed-form optimal
                         2D alignment, for all window pairs (`distance_matrix`)
    contacts.py          foot contacts and the foot-skating measure
    graph.py             transitions, blends, the graph pruned to its largest strongly
                         connected component (`build_graph`)
    synthesis.py         random walks and path following (branch and bound), `read_path`
    search.py            subsequence DTW retrieval on the driven bones (`search_library`)
    similarity_image.py  the similarity matrix as a PNG

Imports point down: formats (retargeting, the default character), the skeleton and IK.
"""
