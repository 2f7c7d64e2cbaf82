cmake_minimum_required(VERSION 3.16)
project(lvla VERSION 0.1.0 LANGUAGES CXX
        DESCRIPTION "Header-only C++17 library for lifelong vision-language-action learning")

if(CMAKE_VERSION VERSION_LESS 3.21)
  string(COMPARE EQUAL "${CMAKE_SOURCE_DIR}" "${PROJECT_SOURCE_DIR}" PROJECT_IS_TOP_LEVEL)
endif()

option(LVLA_BUILD_TESTS "Build the lvla unit tests" ${PROJECT_IS_TOP_LEVEL})
option(LVLA_BUILD_EXAMPLES "Build the lvla examples" ${PROJECT_IS_TOP_LEVEL})
option(LVLA_BUILD_APPS "Build the reproduction programs (apps/) and the diagnostics (tools/); need lvla::sim" ${PROJECT_IS_TOP_LEVEL})
option(LVLA_BUILD_BENCHMARKS "Build the lvla benchmarks" ${PROJECT_IS_TOP_LEVEL})
option(LVLA_BUILD_SIM "Build the MuJoCo xArm7 environment target lvla::sim (needs libmujoco-dev)" ON)
option(LVLA_SANITIZE "Build tests with AddressSanitizer + UndefinedBehaviorSanitizer" OFF)
option(LVLA_BUILD_FUZZERS "Build the libFuzzer targets of tests/fuzz (clang; see scripts/fuzz.sh)" OFF)
option(LVLA_NATIVE "Compile examples, tests and benchmarks with -march=native" ON)
# LVLA_BUILD_PYTHON (the Python module, python/) is declared below, once its dependencies are probed.

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

include(GNUInstallDirs)
include(CMakePackageConfigHelpers)

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(nlohmann_json 3 REQUIRED)

# ---- lvla::lvla: the header-only library -------------------------------------------------
add_library(lvla INTERFACE)
add_library(lvla::lvla ALIAS lvla)
target_compile_features(lvla INTERFACE cxx_std_17)
target_include_directories(lvla INTERFACE
  $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(lvla INTERFACE Eigen3::Eigen nlohmann_json::nlohmann_json)
# Threads for the kernels (lvla::set_num_threads; results do not depend on the count).
option(LVLA_OPENMP "Run lvla's kernels on OpenMP threads when OpenMP is found" ON)
set(LVLA_USE_OPENMP OFF)
if(LVLA_OPENMP)
  find_package(OpenMP QUIET COMPONENTS CXX)
  if(OpenMP_CXX_FOUND)
    target_link_libraries(lvla INTERFACE OpenMP::OpenMP_CXX)
    set(LVLA_USE_OPENMP ON)
  endif()
endif()

# ---- lvla::mpi: lvla/distributed/mpi.hpp over MPI (sweeps over ranks, data-parallel training) --
# On by default when MPI is found (Debian: libopenmpi-dev); without it everything else builds and
# the programs run as one process.
option(LVLA_MPI "Build lvla::mpi and MPI launching into the apps when MPI is found" ON)
set(LVLA_HAVE_MPI OFF)
if(LVLA_MPI)
  find_package(MPI QUIET COMPONENTS CXX)
  if(MPI_CXX_FOUND)
    add_library(lvla_mpi INTERFACE)
    add_library(lvla::mpi ALIAS lvla_mpi)
    set_target_properties(lvla_mpi PROPERTIES EXPORT_NAME mpi)
    target_link_libraries(lvla_mpi INTERFACE lvla MPI::MPI_CXX)
    target_compile_definitions(lvla_mpi INTERFACE LVLA_WITH_MPI=1)
    set(LVLA_HAVE_MPI ON)
    # the launcher FindMPI found beside the MPI it links (a PATH lookup may find another MPI's)
    if(MPIEXEC_EXECUTABLE)
      set(LVLA_MPIEXEC "${MPIEXEC_EXECUTABLE}")
    else()
      find_program(LVLA_MPIEXEC NAMES mpirun mpiexec)
    endif()
  endif()
endif()
message(STATUS "lvla: MPI ${LVLA_HAVE_MPI}")

# ---- lvla::sim: the bundled MuJoCo xArm7 environment (header-only on our side) -------------
set(LVLA_HAVE_SIM OFF)
if(LVLA_BUILD_SIM)
  find_package(mujoco QUIET)
  if(mujoco_FOUND)
    # Debian's mujocoConfig.cmake lists /usr/include/libqhull_r, which may not exist.
    get_target_property(_mj_inc mujoco::mujoco INTERFACE_INCLUDE_DIRECTORIES)
    if(_mj_inc)
      set(_mj_inc_ok "")
      foreach(_d IN LISTS _mj_inc)
        if(EXISTS "${_d}" OR _d MATCHES "^\\$<")
          list(APPEND _mj_inc_ok "${_d}")
        endif()
      endforeach()
      set_target_properties(mujoco::mujoco PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_mj_inc_ok}")
    endif()
    add_library(lvla_sim INTERFACE)
    add_library(lvla::sim ALIAS lvla_sim)
    set_target_properties(lvla_sim PROPERTIES EXPORT_NAME sim)
    target_compile_features(lvla_sim INTERFACE cxx_std_17)
    target_include_directories(lvla_sim INTERFACE
      $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}/include>
      $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
    target_link_libraries(lvla_sim INTERFACE Eigen3::Eigen mujoco::mujoco nlohmann_json::nlohmann_json)
    # Demonstration files (HDF5, LIBERO / robomimic layout), PNG frames (stb_image_write from
    # Debian's libstb-dev) and, where available, OpenMP for the CPU camera.
    # FindHDF5 probes with a C compiler; link its absolute paths so that consumers of the
    # installed package need no HDF5 lookup (nor the C language) of their own.
    enable_language(C)
    find_package(HDF5 REQUIRED COMPONENTS C)
    target_include_directories(lvla_sim SYSTEM INTERFACE ${HDF5_C_INCLUDE_DIRS})
    target_link_libraries(lvla_sim INTERFACE ${HDF5_C_LIBRARIES})
    find_library(LVLA_STB_LIBRARY NAMES stb REQUIRED)
    find_path(LVLA_STB_INCLUDE_DIR NAMES stb/stb_image_write.h REQUIRED)
    target_link_libraries(lvla_sim INTERFACE ${LVLA_STB_LIBRARY})
    find_package(OpenMP QUIET COMPONENTS CXX)
    set(LVLA_SIM_OPENMP OFF)
    if(OpenMP_CXX_FOUND)
      target_link_libraries(lvla_sim INTERFACE OpenMP::OpenMP_CXX)
      set(LVLA_SIM_OPENMP ON)
    endif()
    set(LVLA_HAVE_SIM ON)
  else()
    message(STATUS "lvla: MuJoCo not found; lvla::sim, its tests and the simulator examples are skipped")
  endif()
endif()

# ---- install and export ---------------------------------------------------------------------
install(DIRECTORY include/ DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(TARGETS lvla EXPORT lvlaTargets)
if(LVLA_HAVE_SIM)
  install(TARGETS lvla_sim EXPORT lvlaTargets)
endif()
set(LVLA_CMAKE_DIR ${CMAKE_INSTALL_DATADIR}/cmake/lvla)
install(EXPORT lvlaTargets NAMESPACE lvla:: DESTINATION ${LVLA_CMAKE_DIR})
if(LVLA_HAVE_MPI)
  # its own export file: the package config loads it only where MPI is found, so a consumer
  # without MPI still gets lvla::lvla and lvla::sim
  install(TARGETS lvla_mpi EXPORT lvlaMpiTargets)
  install(EXPORT lvlaMpiTargets NAMESPACE lvla:: DESTINATION ${LVLA_CMAKE_DIR})
endif()
configure_package_config_file(cmake/lvlaConfig.cmake.in
  ${PROJECT_BINARY_DIR}/lvlaConfig.cmake INSTALL_DESTINATION ${LVLA_CMAKE_DIR})
write_basic_package_version_file(${PROJECT_BINARY_DIR}/lvlaConfigVersion.cmake
  COMPATIBILITY SameMinorVersion ARCH_INDEPENDENT)
install(FILES ${PROJECT_BINARY_DIR}/lvlaConfig.cmake ${PROJECT_BINARY_DIR}/lvlaConfigVersion.cmake
  DESTINATION ${LVLA_CMAKE_DIR})

# ---- flags for our own executables ----------------------------------------------------------
add_library(lvla_dev_flags INTERFACE)
target_compile_options(lvla_dev_flags INTERFACE -Wall -Wextra -Wno-unused-parameter)
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU" AND CMAKE_CXX_COMPILER_VERSION VERSION_LESS 13)
  # GCC 12 reports a false '__Y is (may be) used uninitialized' inside its own AVX-512
  # intrinsics (avx512fintrin.h, the `__m512 __Y = __Y;` idiom) wherever Eigen's vectorized
  # exp is inlined under -march=native: thousands of lines per build that would hide real
  # warnings. Fixed in GCC 13.
  target_compile_options(lvla_dev_flags INTERFACE -Wno-maybe-uninitialized -Wno-uninitialized)
endif()
if(LVLA_NATIVE)
  target_compile_options(lvla_dev_flags INTERFACE -march=native)
endif()
if(LVLA_SANITIZE)
  target_compile_options(lvla_dev_flags INTERFACE -fsanitize=address,undefined
                         -fno-sanitize-recover=all -fno-omit-frame-pointer)
  target_link_options(lvla_dev_flags INTERFACE -fsanitize=address,undefined)
endif()

if(LVLA_BUILD_EXAMPLES)
  add_subdirectory(examples)
endif()
if(LVLA_BUILD_APPS AND LVLA_HAVE_SIM)
  add_subdirectory(apps)
  add_subdirectory(tools)
endif()
# ---- the Python module `lvla` (python/; needs lvla::sim, pybind11, Python 3 with NumPy) -----------
# On by default when everything it needs is found; -DLVLA_BUILD_PYTHON=OFF skips the probe.
include(cmake/lvla_python.cmake)
if(LVLA_BUILD_PYTHON)
  add_subdirectory(python)
endif()
if(LVLA_BUILD_BENCHMARKS)
  add_subdirectory(benchmarks)
endif()
# Last: the tests also run the examples, apps and tools that were built above.
if(LVLA_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
