# Installs lvla into a fresh prefix, then configures, builds and runs a consumer project that
# only does find_package(lvla CONFIG REQUIRED) + target_link_libraries(app PRIVATE lvla::lvla),
# and, where lvla was built with MPI (MPIEXEC set), one linking lvla::mpi run under MPIEXEC -n 2.
file(REMOVE_RECURSE "${WORK_DIR}")
file(MAKE_DIRECTORY "${WORK_DIR}")
set(prefix "${WORK_DIR}/prefix")
function(run_step)
  # (a step that hangs, e.g. an MPI runtime that cannot start, fails after 10 minutes)
  execute_process(COMMAND ${ARGN} RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE err TIMEOUT 600)
  if(NOT rc EQUAL 0)
    message(FATAL_ERROR "step failed (${rc}): ${ARGN}\n${out}\n${err}")
  endif()
endfunction()
run_step(${CMAKE_COMMAND} -S "${LVLA_SOURCE_DIR}" -B "${WORK_DIR}/lvla-build" -G "${CMAKE_GENERATOR}"
         -DLVLA_BUILD_TESTS=OFF -DLVLA_BUILD_EXAMPLES=OFF -DLVLA_BUILD_BENCHMARKS=OFF -DLVLA_BUILD_PYTHON=OFF
         -DCMAKE_INSTALL_PREFIX=${prefix})
run_step(${CMAKE_COMMAND} --install "${WORK_DIR}/lvla-build")
run_step(${CMAKE_COMMAND} -S "${LVLA_SOURCE_DIR}/tests/consumer" -B "${WORK_DIR}/consumer-build"
         -G "${CMAKE_GENERATOR}" -DCMAKE_PREFIX_PATH=${prefix} -DCMAKE_BUILD_TYPE=Release -DEXPECT_MPI=${EXPECT_MPI})
run_step(${CMAKE_COMMAND} --build "${WORK_DIR}/consumer-build")
run_step("${WORK_DIR}/consumer-build/lvla_consumer")
if(EXPECT_MPI)
  # where MPI is not found (as on a machine without it), the package still loads without lvla::mpi
  run_step(${CMAKE_COMMAND} -S "${LVLA_SOURCE_DIR}/tests/consumer" -B "${WORK_DIR}/consumer-nompi"
           -G "${CMAKE_GENERATOR}" -DCMAKE_PREFIX_PATH=${prefix} -DCMAKE_BUILD_TYPE=Release
           -DCMAKE_DISABLE_FIND_PACKAGE_MPI=ON)
  run_step(${CMAKE_COMMAND} --build "${WORK_DIR}/consumer-nompi")
  if(EXISTS "${WORK_DIR}/consumer-nompi/lvla_consumer_mpi")
    message(FATAL_ERROR "lvla::mpi was defined although MPI was not found")
  endif()
  # Open MPI refuses root unless told (CI runs as root), and has no single-copy shared memory
  # in containers; no core binding, and more ranks than cores are allowed (Open MPI 4's
  # variables, and PRRTE's for Open MPI 5; other MPI libraries ignore them).
  run_step(${CMAKE_COMMAND} -E env OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
           OMPI_MCA_btl_vader_single_copy_mechanism=none OMPI_MCA_rmaps_base_oversubscribe=1
           OMPI_MCA_hwloc_base_binding_policy=none PRTE_MCA_rmaps_default_mapping_policy=:oversubscribe
           PRTE_MCA_hwloc_default_binding_policy=none
           "${MPIEXEC}" -n 2 "${WORK_DIR}/consumer-build/lvla_consumer_mpi" 2)
endif()
if(EXPECT_MPI)
  message(STATUS "consumer projects (lvla::lvla, and lvla::mpi under ${MPIEXEC} -n 2) built and ran against the installed lvla")
else()
  message(STATUS "consumer project built and ran against the installed lvla")
endif()
