"""The toolkit's stage graph (design section 5)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pipelines.runner import Stage, StageRegistry, replace_section


def _objects_of_datagen(config: Any) -> Any:
    # datagen names its object set; the upstream `objects` run is the one for that set.
    return replace_section(config, "objects", set=config.datagen.objects)


def _objects_of_pushdqn(config: Any) -> Any:
    # The training heaps' object set; train-maskrg keeps the dataset's.
    return replace_section(config, "objects", set=config.pushdqn.objects)


def _objects_inputs(config: Any) -> dict[str, Any]:
    from datagen.objects import set_input_hashes

    return set_input_hashes(config.objects)


# Third-party packages whose version can change what a stage writes, fingerprinted with it (an
# upgrade of one makes a new run; `pipelines status` says which changed). Figure and recording
# libraries (matplotlib, rerun-sdk) are left out: they change how results look, not the results.
# A stage lists what it computes with itself; what its upstream runs used is in their
# fingerprints already.
GEOMETRY_PACKAGES = ("numpy", "scipy", "trimesh", "manifold3d", "networkx", "coacd")
SIMULATION_PACKAGES = ("numpy", "mujoco", "opencv-python-headless", "pycocotools")
LEARNING_PACKAGES = ("numpy", "torch", "torchvision", "opencv-python-headless", "pycocotools")
EVALUATION_PACKAGES = (*LEARNING_PACKAGES, "faster-coco-eval")
PUSHING_PACKAGES = (*LEARNING_PACKAGES, "mujoco", "gymnasium")


def _heap_inputs(config: Any) -> dict[str, Any]:
    from pushdqn.eval_plan import heap_input_hashes

    return heap_input_hashes(config.pushdqn_eval)


def frozen_objects_config(config: Any, object_set: str) -> Any:
    """`config` with its `objects` section set to the frozen meshes of a benchmark heap's object
    set (`pushdqn_eval.objects_dir`/benchmark-<set>), decomposed with the config's settings."""
    from datagen.object_sets import MANIFEST
    from pushdqn.heaps import HeapError, frozen_set_name

    objects_dir = Path(config.pushdqn_eval.objects_dir)
    name = frozen_set_name(object_set)
    if not (objects_dir / name / MANIFEST).is_file():
        raise HeapError(
            f"the heaps of object set '{object_set}' load from its frozen meshes in "
            f"{objects_dir / name}, which are missing: restore them with `git checkout -- "
            f"{objects_dir}`, point pushdqn_eval.objects_dir at them, or make new heaps (and "
            "their frozen meshes) with `python scripts/make_benchmark_heaps.py --freeze`"
        )
    return replace_section(config, "objects", set=name, objects_root=str(objects_dir))


def _scorer_run(config: Any) -> dict[str, tuple[str, Any]]:
    # Push-DQN scores with the train-maskrg run of its config, unless it names a checkpoint.
    return {} if config.pushdqn.scorer_checkpoint else {"train-maskrg": ("train-maskrg", config)}


def _scorer_inputs(config: Any) -> dict[str, Any]:
    named = config.pushdqn.scorer_checkpoint
    return _named_checkpoint("pushdqn.scorer_checkpoint", named, "scorer_checkpoint_sha256")


def _eval_maskrg_run(config: Any) -> dict[str, tuple[str, Any]]:
    # eval-maskrg evaluates the train-maskrg run of its config, unless it names a checkpoint.
    if config.maskrg_eval.checkpoint_file:
        return {}
    return {"train-maskrg": ("train-maskrg", config)}


def _eval_maskrg_inputs(config: Any) -> dict[str, Any]:
    named = config.maskrg_eval.checkpoint_file
    return _named_checkpoint("maskrg_eval.checkpoint_file", named, "checkpoint_sha256")


def _named_checkpoint(key: str, named: str, field: str) -> dict[str, Any]:
    """A checkpoint a config names instead of its train-maskrg run, fingerprinted by content."""
    from common.files import file_sha256
    from pipelines.errors import StageError

    if not named:
        return {}
    if not Path(named).is_file():
        raise StageError(
            f"{key}: no file at {named}; point it at a Mask-RG checkpoint (a train-maskrg run's "
            "checkpoints/best.pt) or leave it empty to use the model this config trains"
        )
    return {field: file_sha256(Path(named))}


def _eval_pushdqn_upstream(config: Any) -> dict[str, tuple[str, Any]]:
    return _heap_object_runs(config) | _scorer_run(config)


def _eval_pushdqn_inputs(config: Any) -> dict[str, Any]:
    return _heap_inputs(config) | _scorer_inputs(config)


def _heap_object_runs(config: Any) -> dict[str, tuple[str, Any]]:
    """One `objects` run per object set the benchmark heaps are made of, from its frozen meshes.
    A set whose heaps or frozen meshes are missing plans none: the run says how to make them."""
    from pushdqn.eval_plan import heap_object_sets
    from pushdqn.heaps import HeapError

    runs = {}
    for name in heap_object_sets(config.pushdqn_eval):
        try:
            runs[f"objects:{name}"] = ("objects", frozen_objects_config(config, name))
        except HeapError:
            continue
    return runs


# Where and on how many processes scenes are made: never what they are.
DATAGEN_PLACE = ("datagen.workers", "datagen.executor", "datagen.ray_address")

STAGES = StageRegistry(
    [
        Stage(
            name="objects",
            description="build or import an object set and convex-decompose it (coacd)",
            config_keys=("objects",),
            unfingerprinted=("objects.workers",),
            packages=GEOMETRY_PACKAGES,
            entry="datagen.objects_stage:run_objects",
            inputs=_objects_inputs,
        ),
        Stage(
            name="datagen",
            description="drop heaps, render depth and masks, write a COCO depth dataset",
            upstream=("objects",),
            config_keys=("seed", "datagen"),
            unfingerprinted=DATAGEN_PLACE,
            packages=SIMULATION_PACKAGES,
            entry="datagen.stage:run_datagen",
            upstream_config=_objects_of_datagen,
            card="datagen.card:write_card",
        ),
        Stage(
            name="layouts",
            description="lay the dataset's objects out apart on the table: the scorer's M ceiling",
            upstream=("objects",),
            config_keys=("seed", "datagen", "layouts"),
            unfingerprinted=DATAGEN_PLACE,
            packages=SIMULATION_PACKAGES,
            entry="datagen.layouts_stage:run_layouts",
            upstream_config=_objects_of_datagen,
        ),
        Stage(
            name="train-maskrg",
            description="train the depth-only Mask R-CNN reward generator",
            upstream=("datagen",),
            config_keys=("seed", "maskrg"),
            # How fast it runs, not what it learns: a run resumes whatever their value.
            unfingerprinted=(
                "maskrg.loader_workers",
                "maskrg.threads",
                "maskrg.log_every_iters",
                "maskrg.checkpoint_every_iters",
            ),
            # faster-coco-eval scores validation, which picks best.pt.
            packages=EVALUATION_PACKAGES,
            entry="maskrg.stage:run_train",
        ),
        Stage(
            name="eval-maskrg",
            description="COCO evaluation report of a trained Mask-RG",
            upstream=("datagen", "layouts"),  # and train-maskrg, unless it names a checkpoint
            config_keys=("maskrg_eval",),
            unfingerprinted=("maskrg_eval.threads",),
            packages=EVALUATION_PACKAGES,
            entry="maskrg.eval_stage:run_eval",
            config_upstream=_eval_maskrg_run,
            inputs=_eval_maskrg_inputs,
        ),
        Stage(
            name="train-pushdqn",
            description="train the pushing Deep Q-Network with the Mask-RG reward",
            upstream=("objects",),  # and train-maskrg, unless pushdqn.scorer_checkpoint is set
            config_keys=("seed", "datagen", "pushdqn"),
            unfingerprinted=(
                "pushdqn.threads",
                "pushdqn.checkpoint_every",
                "pushdqn.plot_every",
                *DATAGEN_PLACE,
            ),
            # More iterations continue a run from its checkpoint (pushdqn.train resumes exactly).
            extendable=("pushdqn.iterations",),
            packages=PUSHING_PACKAGES,
            entry="pushdqn.stage:run_train",
            upstream_config=_objects_of_pushdqn,
            config_upstream=_scorer_run,
            inputs=_scorer_inputs,
        ),
        Stage(
            name="eval-pushdqn",
            description="the Table I benchmark: Push-DQN against the heuristic and random pushes",
            upstream=("train-pushdqn",),  # and the scorer's run, as train-pushdqn has it
            # layouts: how the cell ceilings lay the heaps out (pushdqn.eval_ceiling)
            config_keys=("seed", "datagen", "layouts", "pushdqn_eval"),
            unfingerprinted=(
                "pushdqn_eval.workers",
                "pushdqn_eval.threads",
                *DATAGEN_PLACE,
            ),
            packages=PUSHING_PACKAGES,
            entry="pushdqn.eval_stage:run_eval",
            config_upstream=_eval_pushdqn_upstream,
            inputs=_eval_pushdqn_inputs,
        ),
    ]
)
