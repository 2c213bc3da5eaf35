"""The sample library (the CMU clips of ../shared/assets/bvh/cmu) built once per session,
and its motion graph."""

from __future__ import annotations

import pytest

from tests.support.paths import ASSETS

CMU = ASSETS / "bvh" / "cmu"


@pytest.fixture(scope="session")
def cmu_library_path(tmp_path_factory: pytest.TempPathFactory):
    from rig.library.index import build_library

    if not CMU.is_dir():
        pytest.skip(f"the CMU sample clips are not at {CMU}")
    path = tmp_path_factory.mktemp("library") / "cmu.lib"
    build_library([CMU], path)
    return path


@pytest.fixture(scope="session")
def cmu_library(cmu_library_path):
    from rig.library.index import load_library

    return load_library(cmu_library_path)


@pytest.fixture(scope="session")
def cmu_graph(cmu_library):
    from rig.library.graph import build_graph

    return build_graph(cmu_library)
