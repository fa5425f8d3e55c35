import site
import sys
import sysconfig
from glob import glob
from pathlib import Path

from setuptools import Extension, find_packages, setup
from setuptools.command.build_ext import build_ext

package_name = "energy_safety_controller"


def eigen_include() -> str:
    """Eigen 3's headers: the cmeel-eigen wheel's (PyPI), else the system's (a ROS install's `eigen`)."""
    sites = [sysconfig.get_paths()["purelib"], *site.getsitepackages(), *sys.path]   # colcon moves purelib
    candidates = list(dict.fromkeys([Path(p) / "cmeel.prefix" / "include" / "eigen3" for p in sites if p]
                                    + [Path(sys.prefix) / "include" / "eigen3", Path("/usr/include/eigen3"),
                                       Path("/usr/local/include/eigen3")]))
    for c in candidates:
        if (c / "Eigen" / "Dense").exists():
            return str(c)
    sys.exit("energy_safety_controller: Eigen 3 headers not found (pip install cmeel-eigen, or the `eigen` rosdep key); "
             "looked for cmeel.prefix/include/eigen3 on sys.path, then include/eigen3 in the prefix, /usr and /usr/local")


def pinocchio_prefix() -> Path:
    """The prefix of Pinocchio's and coal's C++ headers and libraries: the pin wheel's cmeel prefix
    (PyPI), else a ROS install's (ros-jazzy-pinocchio, ros-jazzy-coal)."""
    sites = [sysconfig.get_paths()["purelib"], *site.getsitepackages(), *sys.path]
    candidates = [Path(p) / "cmeel.prefix" for p in sites if p] + [Path(sys.prefix), Path("/opt/ros/jazzy"), Path("/usr")]
    for c in dict.fromkeys(candidates):
        if (c / "include" / "pinocchio" / "algorithm" / "crba.hpp").exists() and \
                (c / "include" / "coal" / "distance.h").exists() and \
                any((c / lib / "libpinocchio_default.so").exists() and (c / lib / "libcoal.so").exists()
                    for lib in ("lib", "lib64")):
            return c
    sys.exit("energy_safety_controller: Pinocchio's and coal's C++ headers and libraries (libpinocchio_default, "
             "libcoal) not found (pip install pin, or the `pinocchio` rosdep key); looked in cmeel.prefix on sys.path, "
             "the prefix, /opt/ros/jazzy and /usr")


def arm_model() -> Extension:
    """The tick's compiled model stage and the whole arm's pairs (src/arm_model.cpp; dynamics.RobotModel
    and collision.PairQueries are its references), against the Pinocchio and coal that pinocchio's
    Python bindings load."""
    import pybind11  # noqa: PLC0415 - tick_kernels() has checked it
    prefix = pinocchio_prefix()
    lib = next(str(prefix / d) for d in ("lib", "lib64") if (prefix / d / "libpinocchio_default.so").exists())
    # the compile definitions of pinocchio's CMake target (lib/cmake/pinocchio/pinocchioTargets.cmake)
    defs = [("BOOST_MPL_LIMIT_LIST_SIZE", "30"), ("BOOST_MPL_LIMIT_VECTOR_SIZE", "30"),
            ("BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS", None), ("BOOST_FUSION_INVOKE_MAX_ARITY", "12"),
            ("PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION", None), ("EIGEN_NO_DEBUG", None),
            ("COAL_BACKWARD_COMPATIBILITY_WITH_HPP_FCL", None)]   # coal's (its octree's left out: not used)
    return Extension(f"{package_name}._arm_model", ["src/arm_model.cpp"],
                     include_dirs=[pybind11.get_include(), str(prefix / "include"), eigen_include()],
                     define_macros=defs, library_dirs=[lib], libraries=["pinocchio_default", "coal"],
                     runtime_library_dirs=[lib], language="c++",
                     extra_compile_args=["-std=c++17", "-fvisibility=hidden", "-g0"])


def tick_kernels() -> Extension:
    """The compiled kernels of the tick (src/tick_kernels.cpp; qp.py holds their Python references)."""
    try:
        import pybind11  # noqa: PLC0415
    except ImportError:
        sys.exit("energy_safety_controller: pybind11 is needed to build the tick's compiled kernels "
                 "(pip install pybind11, or the `pybind11-dev` rosdep key)")
    return Extension(f"{package_name}._tick_kernels", ["src/tick_kernels.cpp"],
                     include_dirs=[pybind11.get_include(), eigen_include(), "src/daqp/include"], language="c++",
                     extra_compile_args=["-std=c++17", "-fvisibility=hidden", "-DEIGEN_NO_DEBUG",
                                         "-g0"])   # no debug info: 20 s of g++ instead of 57

# DAQP's C sources (src/daqp, MIT), the release of the daqp wheel, with the wheel's own flags; the
# compiled kernels call it within the tick (qp.daqp_signed)
DAQP = ("daqp", {"sources": sorted(glob("src/daqp/src/*.c")), "include_dirs": ["src/daqp/include"],
                 "cflags": ["-O3", "-fPIC", "-fvisibility=hidden", "-fassociative-math", "-fno-signed-zeros", "-fno-trapping-math"]})

class BuildExt(build_ext):
    """build_ext after build_clib (DAQP), whichever command asked for the extensions; the two
    extensions' g++ side by side unless -j says otherwise."""

    def finalize_options(self):
        super().finalize_options()
        if self.parallel is None:
            self.parallel = True

    def run(self):
        self.run_command("build_clib")
        super().run()


setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/config/body_regions", glob("config/body_regions/*.yaml")),
        ("share/" + package_name + "/urdf", glob("urdf/*.urdf")),
    ],
    libraries=[DAQP],
    cmdclass={"build_ext": BuildExt},
    ext_modules=[tick_kernels(), arm_model()],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="energy_safety_controller developers",
    maintainer_email="dev@energy-safety.example",
    description="Kinetic-energy safety QP controller for robots sharing their workspace with humans",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "paper_experiments = energy_safety_controller.experiments:main",
            "controller_node = energy_safety_controller.ros.controller_node:main",
            "sim_node = energy_safety_controller.ros.sim_node:main",
            "control_node = energy_safety_controller.ros.control_node:main",
            "obstacle_node = energy_safety_controller.ros.obstacle_node:main",
            "human_node = energy_safety_controller.ros.human_node:main",
            "human_experiment = energy_safety_controller.human_experiment:main",
            "contact_experiment = energy_safety_controller.contact_experiment:main",
            "bag_recorder = energy_safety_controller.ros.bag_recorder:main",
            "plot_bag = energy_safety_controller.plot_bag:main",
            "bringup = energy_safety_controller.ros.bringup:main",
            "ros2lite = energy_safety_controller.ros.cli:main",
        ],
    },
)
