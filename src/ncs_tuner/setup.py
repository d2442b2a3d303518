from setuptools import find_packages, setup

package_name = "ncs_tuner"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        # the paper's transcribed tables (docs/, relative to this package's folder), found at run
        # time through the ament index (ncs_tuner.study.load_tables)
        ("share/" + package_name, ["../../docs/paper_tables.yaml"]),
    ],
    install_requires=['ncs-core', 'ncs-plant', 'ncs-netem', 'ncs-engine', 'numpy', 'scipy', 'cma',
                      'ncs-ros', 'ncs-bringup'],  # these two: the node
    zip_safe=True,
    maintainer="NCS testbed maintainers",
    description="GA, Differential Evolution and CMA-ES tuning on a noisy cost, the paper study, tuner node.",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "tuner_node = ncs_tuner.node:main"
        ],
        # the tuner's subcommands of `ncs` (package ncs_cli): tune, study, sweep; and the main job
        "ncs.commands": ["tuner = ncs_tuner.cli:register", "main = ncs_tuner.main_job:register"],
    },
)
