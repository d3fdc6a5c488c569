"""The toolkit's stage graph (design section 5)."""

from __future__ import annotations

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


# What training computes with. Left out on purpose: maskrg.config (the resolved config values are
# fingerprinted themselves), errors (messages), plots (curves.png) and stage (a thin wrapper that
# also holds the evaluation's entry point).
TRAIN_MASKRG_MODULES = tuple(
    f"maskrg.{m}"
    for m in ("checkpoint", "cocoeval", "data", "inference", "model", "train")
) + ("common.files", "common.runlog", "common.torch_runtime")

# What Push-DQN training computes with: the environment, the network, replay and the loop, the
# frozen scorer's inference path, and all of datagen (the heaps and their physics). Left out on
# purpose: errors, plots (failure_rate.png), play and the benchmark, so building the evaluation
# does not throw away a trained Q-network.
TRAIN_PUSHDQN_MODULES = (
    tuple(
        f"pushdqn.{m}"
        for m in (
            "actions",
            "baselines",
            "config",
            "env",
            "heaps",
            "heightmap",
            "policy",
            "replay",
            "reward",
            "scoring",
            "stage",
            "train",
        )
    )
    + tuple(
        f"maskrg.{m}"
        for m in ("checkpoint", "config", "data", "inference", "model", "scorer")
    )
    + ("datagen", "common.files", "common.runlog", "common.torch_runtime")
)

# The evaluation runs training's environment and scorer, the benchmark and its report.
EVAL_PUSHDQN_MODULES = TRAIN_PUSHDQN_MODULES + (
    "pushdqn.benchmark",
    "pushdqn.eval_config",
    "pushdqn.metrics",
    "pushdqn.play",
    "pushdqn.report",
    "maskrg.overlay",
    "pipelines.evaluation",
)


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
    from pipelines.evaluation import heap_input_hashes

    return heap_input_hashes(config)


STAGES = StageRegistry(
    [
        Stage(
            name="objects",
            description="build or import an object set and convex-decompose it (coacd)",
            config_keys=("objects",),
            unfingerprinted=("objects.workers",),
            code_packages=("datagen", "common"),
            packages=GEOMETRY_PACKAGES,
            entry="datagen.stage:run_objects",
            inputs=_objects_inputs,
        ),
        Stage(
            name="datagen",
            description="drop heaps, render depth and masks, write a COCO depth dataset",
            upstream=("objects",),
            config_keys=("seed", "datagen"),
            unfingerprinted=("datagen.workers",),
            code_packages=("datagen", "common"),
            packages=SIMULATION_PACKAGES,
            entry="datagen.stage:run_datagen",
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
            # The modules training runs: adding to maskrg (the report, the scorer) or editing the
            # evaluation does not invalidate a trained model.
            code_packages=TRAIN_MASKRG_MODULES,
            # faster-coco-eval scores validation, which picks best.pt.
            packages=EVALUATION_PACKAGES,
            entry="maskrg.stage:run_train",
        ),
        Stage(
            name="eval-maskrg",
            description="COCO evaluation report of a trained Mask-RG",
            upstream=("train-maskrg", "datagen"),
            config_keys=("maskrg_eval",),
            unfingerprinted=("maskrg_eval.threads",),
            code_packages=("maskrg", "common"),
            packages=EVALUATION_PACKAGES,
            entry="maskrg.stage:run_eval",
        ),
        Stage(
            name="train-pushdqn",
            description="train the pushing Deep Q-Network with the Mask-RG reward",
            upstream=("train-maskrg", "objects"),
            config_keys=("seed", "datagen", "pushdqn"),
            unfingerprinted=(
                "pushdqn.threads",
                "pushdqn.checkpoint_every",
                "pushdqn.plot_every",
                "datagen.workers",
            ),
            code_packages=TRAIN_PUSHDQN_MODULES,
            packages=PUSHING_PACKAGES,
            entry="pushdqn.stage:run_train",
            upstream_config=_objects_of_pushdqn,
        ),
        Stage(
            name="eval-pushdqn",
            description="the Table I benchmark: Push-DQN against the heuristic and random pushes",
            upstream=("train-pushdqn", "train-maskrg"),
            config_keys=("seed", "datagen", "pushdqn_eval"),
            unfingerprinted=(
                "pushdqn_eval.workers",
                "pushdqn_eval.threads",
                "datagen.workers",
            ),
            code_packages=EVAL_PUSHDQN_MODULES,
            packages=PUSHING_PACKAGES,
            entry="pipelines.evaluation:run_eval_pushdqn",
            inputs=_heap_inputs,
        ),
    ]
)
