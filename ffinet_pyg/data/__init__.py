"""Read scene -> decompose -> build graph -> cached dataset."""

from .av2_reader import (LANE_MARK_TYPES, LANE_TYPES, OBJECT_TYPES, MapArrays, ScenarioArrays,
                         find_scenario_files, lane_centerlines, read_map, read_scenario)
from .dataset import AV2Dataset, PreprocessError, load_scene, process_scene, process_split
from .decompose import DecomposedScene, decompose
from .errors import SceneError
from .graph import (A2A, A2L, L2A, L2L, NEAREST_AGENT, NEAREST_LANE, add_radius_edges,
                    build_scene_graph, lane_relation_names, nearest_source, radius_edges)

__all__ = [
    "AV2Dataset", "SceneError", "ScenarioArrays", "MapArrays", "DecomposedScene",
    "read_scenario", "read_map", "find_scenario_files", "lane_centerlines", "decompose",
    "build_scene_graph", "add_radius_edges", "radius_edges", "nearest_source",
    "lane_relation_names", "process_scene", "process_split", "load_scene", "PreprocessError",
    "OBJECT_TYPES", "LANE_TYPES", "LANE_MARK_TYPES",
    "A2L", "L2A", "A2A", "L2L", "NEAREST_LANE", "NEAREST_AGENT",
]
