# qpik's compiled kernel: one nanobind module on the Pinocchio (with its Eigen and
# Boost) that the installed `pin` wheel ships, found through its CMake config.
cmake_minimum_required(VERSION 3.18)
project(qpik_kernel LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.10 REQUIRED COMPONENTS Interpreter Development.Module)

# The wheels' CMake configs: Pinocchio, coal, Boost, Eigen live under
# site-packages/cmeel.prefix, nanobind tells where its own is.
execute_process(
  COMMAND "${Python_EXECUTABLE}" -c "import sysconfig; print(sysconfig.get_paths()['purelib'])"
  OUTPUT_VARIABLE QPIK_SITE_PACKAGES OUTPUT_STRIP_TRAILING_WHITESPACE COMMAND_ERROR_IS_FATAL ANY)
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
  OUTPUT_VARIABLE QPIK_NANOBIND_DIR OUTPUT_STRIP_TRAILING_WHITESPACE COMMAND_ERROR_IS_FATAL ANY)
list(APPEND CMAKE_PREFIX_PATH "${QPIK_SITE_PACKAGES}/cmeel.prefix" "${QPIK_NANOBIND_DIR}")

find_package(nanobind CONFIG REQUIRED)
find_package(pinocchio CONFIG REQUIRED)

nanobind_add_module(qpik_kernel NB_STATIC
  src/module.cpp
  src/arm.cpp
  src/box_qp.cpp
  src/collision.cpp
  src/ik_search.cpp
  src/lapack.cpp
  src/row_qp.cpp
  src/step.cpp)
target_link_libraries(qpik_kernel PRIVATE pinocchio::pinocchio)
# The wheels' shared libraries are found where the Python `pin` package loads them from.
set_target_properties(qpik_kernel PROPERTIES
  INSTALL_RPATH "${QPIK_SITE_PACKAGES}/cmeel.prefix/lib"
  BUILD_WITH_INSTALL_RPATH ON)

install(TARGETS qpik_kernel LIBRARY DESTINATION .)
