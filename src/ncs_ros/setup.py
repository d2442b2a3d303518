from setuptools import find_packages, setup

package_name = "ncs_ros"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["ncs-core", "numpy"],
    zip_safe=True,
    maintainer="NCS testbed maintainers",
    description="ROS 2 plumbing shared by the NCS testbed's nodes: QoS, topic names, stamps, lane blocks, "
                "declared parameters, the spin loop.",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={"console_scripts": []},
)
