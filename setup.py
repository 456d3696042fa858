"""ament_python package `sdv`: seven Python packages, one console script per node and CLI."""

from glob import glob

from setuptools import find_packages, setup

package_name = "sdv"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    package_data={
        "sdv_language": ["checkpoints/*.pt", "checkpoints/*.md"],
        "sdv_perception": ["checkpoints/*.pt", "checkpoints/*.md"],
        "sdv_control.policy": ["checkpoints/*.pt", "checkpoints/*.md"],
    },
    include_package_data=True,
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
        (
            "share/" + package_name + "/checkpoints",
            glob("sdv_language/checkpoints/*.pt")
            + glob("sdv_perception/checkpoints/*.pt")
            + glob("sdv_control/policy/checkpoints/*.pt"),
        ),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="sdv developers",
    maintainer_email="dev@sdv.invalid",
    description="Language-conditioned self-driving stack on ROS 2 Jazzy and PyBullet.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            # nodes (ros2 run sdv <name>)
            "town_sim = sdv_sim.sim_node:main",
            "expert = sdv_control.expert_node:main",
            "instruction_encoder = sdv_language.encoder_node:main",
            "recorder = sdv_bench.data.recorder_node:main",
            "segmenter = sdv_perception.segmenter_node:main",
            "policy = sdv_control.policy.runtime.policy_node:main",
            "benchmark = sdv_bench.benchmark_node:main",
            "viewer = sdv_bench.viewer.viewer_node:main",
            "safety_driver = sdv_control.intervention_node:main",
            # CLIs
            "sdv-demo = sdv_bench.demo:main",
            "sdv-town-map = sdv_sim.map_cli:main",
            "sdv-sim-bench = sdv_sim.sim_bench:main",
            "sdv-expert-bench = sdv_control.expert_bench:main",
            "sdv-say = sdv_language.say_cli:main",
            "sdv-keystore = sdv_language.keystore_cli:main",
            "sdv-collect = sdv_bench.data.collect:main",
            "sdv-dataset-stats = sdv_bench.data.stats:main",
            "sdv-replay = sdv_bench.data.replay:main",
            "sdv-dataset-bench = sdv_bench.data.dataset_bench:main",
            "sdv-train-segmenter = sdv_perception.train:main",
            "sdv-eval-segmenter = sdv_perception.evaluate:main",
            "sdv-segmenter-bench = sdv_bench.segmenter_bench:main",
            "sdv-train-instruction-classifier = sdv_language.classifier:main",
            "sdv-distill-instruction-encoder = sdv_language.distill:main",
            "sdv-train-understanding = sdv_language.understanding_train:main",
            "sdv-train-policy = sdv_control.policy.training.policy:main",
            "sdv-train-lamp = sdv_control.policy.training.lamp:main",
            "sdv-train-stop = sdv_control.policy.training.stop_sign:main",
            "sdv-landmark-data = sdv_control.policy.training.landmark_data:main",
            "sdv-train-landmark = sdv_control.policy.training.landmark:main",
            "sdv-pretrain-modelv1-nlp = sdv_control.policy.network.modelv1_text:main",
            "sdv-cache-segmentation = sdv_perception.cache_predictions:main",
            "sdv-closed-loop = sdv_bench.closed_loop:main",
            "sdv-benchmark = sdv_bench.benchmark:main",
            "sdv-benchmark-compare = sdv_bench.compare:main",
            "sdv-results = sdv_bench.results:main",
            "sdv-language-bench = sdv_language.language_bench:main",
            "sdv-instruction-latency = sdv_bench.instruction_latency:main",
            "sdv-graph = sdv_bench.graph:main",
            "sdv-graph-bench = sdv_bench.graph_bench:main",
            "sdv-policy-bench = sdv_control.policy.runtime.inference_bench:main",
            "sdv-saliency = sdv_control.policy.network.saliency:main",
        ],
    },
)
