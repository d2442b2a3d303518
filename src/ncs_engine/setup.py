from setuptools import find_packages, setup

package_name = "ncs_engine"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["lockstep.c"]},  # the lock-step kernel's source, built on first use
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=['ncs-core', 'ncs-plant', 'ncs-controller', 'ncs-netem', 'numpy', 'scipy', 'numba', 'matplotlib'],
    zip_safe=False,  # the lock-step kernel is compiled beside its source
    maintainer="NCS testbed maintainers",
    description="In-process batched engine for the networked loop, cost functionals, the ncs command line.",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "ncs = ncs_engine.cli:main"
        ],
    },
)
