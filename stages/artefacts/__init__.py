"""The artefact contract: one module per schema (names, versions, layouts, read/write
helpers), the atomic-write and provenance plumbing they share (``io``), GNN checkpoints
(``checkpoint``) and the JSON summaries of evaluations (``summaries``).

Readers refuse another schema or version with a message naming the command that
regenerates the file.
"""

from stages.artefacts.dataset import DATASET, DATASET_ARRAYS, dataset_rounds, read_dataset, write_dataset
from stages.artefacts.io import (GNNNAV_VERSION, Schema, atomic_h5, atomic_write_bytes, atomic_write_text, check_made_from,
                                 open_artefact, pack_rings, provenance, sha256_file, sha256_json, unpack_rings)
from stages.artefacts.instances import INSTANCES, InstanceSet, read_instances, write_instances
from stages.artefacts.maps import MAPS, MapData, map_id, read_maps, write_maps
from stages.artefacts.rollouts import (EPISODE_ARRAYS, ROLLOUTS, Episode, iter_rollouts, merge_shards, read_rollouts,
                                       write_rollouts)
from stages.artefacts.modulator_dataset import MODULATOR_DATASET
from stages.artefacts.routers import ROUTERS, RouterGraph, merge_routers, read_routers, write_routers

SCHEMAS = {s.name: s for s in (MAPS, ROUTERS, ROLLOUTS, DATASET, MODULATOR_DATASET, INSTANCES)}

__all__ = ["DATASET", "DATASET_ARRAYS", "EPISODE_ARRAYS", "GNNNAV_VERSION", "INSTANCES", "InstanceSet", "MAPS", "MODULATOR_DATASET", "ROLLOUTS", "ROUTERS", "SCHEMAS", "Episode", "MapData",
           "RouterGraph", "Schema", "atomic_h5", "atomic_write_bytes", "atomic_write_text", "check_made_from", "dataset_rounds", "iter_rollouts", "map_id", "merge_shards",
           "open_artefact", "pack_rings", "provenance", "read_dataset", "read_instances", "read_maps", "read_rollouts", "read_routers", "merge_routers", "sha256_file",
           "sha256_json", "unpack_rings", "write_dataset", "write_instances", "write_maps", "write_rollouts", "write_routers"]
