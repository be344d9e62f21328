"""Package list for setuptools (everything else is in pyproject.toml).

templates/ stays a top-level folder of the repository and is installed as the data package
real2sim.templates, so a wheel carries it and an editable install maps it in place.
"""

from setuptools import find_packages, setup

setup(
    packages=find_packages(include=["real2sim", "real2sim.*"]) + ["real2sim.templates"],
    package_dir={"real2sim.templates": "templates"},
)
