"""Installation script for sb3_marl_gnn."""

from setuptools import find_packages, setup

with open("README.md", encoding="utf-8") as f:
    long_description = f.read()

setup(
    name="sb3_marl_gnn",
    version="0.1.0",
    description=(
        "Multi-agent RL with graph-neural-network critics for Stable-Baselines3: "
        "MADDPG, MADDPGv2 and MAPPO on a vectorised PettingZoo area-defence game."
    ),
    long_description=long_description,
    long_description_content_type="text/markdown",
    packages=find_packages(exclude=["tests", "tests.*", "benchmarks"]),
    python_requires=">=3.10",
    install_requires=[
        "stable-baselines3>=2.9",
        "pettingzoo>=1.27",
        "supersuit>=3.11",
        "gymnasium>=1.0",
        "torch",
        "torch-geometric>=2.8",
        "numpy",
        "pyyaml",
        "pygame",
        "pillow",
        "optuna",
        "matplotlib",
        "imageio",
        "imageio-ffmpeg",
        # Interval estimates of the study report and every figure (sb3_marl_gnn/common/intervals.py).
        "rliable>=1.2",
        "scipy",
        # rliable 1.2 pins arch<8, and arch 7 fails to import under pandas 3 (docs/study.md).
        "pandas<3",
    ],
    extras_require={
        "test": [
            "pytest",
            "pytest-timeout",
            "ruff",
            "mpe2",
            "tqdm",
            "rich",
            "tensorboard",
            "psycopg2-binary",
        ],
        # zoo study --executor ray (docs/study.md, "Executors")
        "distributed": ["ray>=2.9"],
    },
    entry_points={"console_scripts": ["sb3-marl-gnn-zoo=sb3_marl_gnn.zoo.cli:console_main"]},
    license="MIT",
)
