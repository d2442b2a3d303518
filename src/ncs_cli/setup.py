from setuptools import find_packages, setup

package_name = "ncs_cli"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["ncs-core"],
    zip_safe=True,
    maintainer="NCS testbed maintainers",
    description="The ncs command: top-level parser, error handling and exit codes; subcommands come from "
                "the ncs.commands entry points of the installed packages.",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "ncs = ncs_cli.cli:main",
        ],
    },
)
