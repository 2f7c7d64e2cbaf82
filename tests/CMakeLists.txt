find_package(Catch2 2 REQUIRED)

# One Catch2 main compiled once; every module's cases in a few translation units (Eigen-heavy
# templates compile slowly on 2 cores). New unit-test files go in tests/unit/test_<module>.cpp.
add_library(lvla_catch_main OBJECT support/catch_main.cpp)
target_link_libraries(lvla_catch_main PUBLIC Catch2::Catch2 lvla_dev_flags)
# Eigen assertions become exceptions and the runtime no-malloc check is on in every test TU.
set(LVLA_TEST_EIGEN_CONFIG -include ${CMAKE_CURRENT_SOURCE_DIR}/support/eigen_test_config.hpp)
target_compile_options(lvla_catch_main PRIVATE ${LVLA_TEST_EIGEN_CONFIG})
if(LVLA_SANITIZE)
  # Catch2's runner is third-party code: instrumenting it quadruples its compile time and checks
  # nothing of ours (the test executables still link the sanitizer runtimes).
  target_compile_options(lvla_catch_main PRIVATE -fno-sanitize=all)
endif()

# Fails to compile when lvla/core pulls in JSON or POSIX headers.
add_library(lvla_core_purity OBJECT support/core_purity.cpp)
target_link_libraries(lvla_core_purity PRIVATE lvla::lvla)

file(GLOB LVLA_UNIT_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/unit/test_*.cpp)
add_executable(lvla_tests ${LVLA_UNIT_TEST_SOURCES} $<TARGET_OBJECTS:lvla_catch_main>)
add_dependencies(lvla_tests lvla_core_purity)
target_include_directories(lvla_tests PRIVATE ${CMAKE_CURRENT_SOURCE_DIR} ${PROJECT_SOURCE_DIR}/tools)  # tools/linear_probe.hpp
target_link_libraries(lvla_tests PRIVATE lvla::lvla Catch2::Catch2 lvla_dev_flags)
target_compile_options(lvla_tests PRIVATE ${LVLA_TEST_EIGEN_CONFIG})
# Unity build in two batches: the test files instantiate the same Eigen-heavy templates (the
# transformer, the policy, the learners in float and double), and compiling each instantiation
# once per batch instead of once per file cuts the suite's compile time by about a third (more
# under the sanitizers). Two batches keep both cores busy. Test files therefore keep their helpers
# in distinct names (a file's anonymous namespace is shared with the rest of its batch).
option(LVLA_UNITY_TESTS "Compile the unit tests as a unity build (two batches)" ON)
if(LVLA_UNITY_TESTS)
  list(LENGTH LVLA_UNIT_TEST_SOURCES _n_unit)
  math(EXPR _batch "(${_n_unit} + 1) / 2")
  set_target_properties(lvla_tests PROPERTIES UNITY_BUILD ON UNITY_BUILD_BATCH_SIZE ${_batch})
endif()

# One ctest entry per module tag, so `ctest -j2` spreads them and a failure names its module.
set(LVLA_TEST_TAGS core nn io optim lora diffusion policy replay lifelong)
foreach(tag IN LISTS LVLA_TEST_TAGS)
  add_test(NAME unit.${tag} COMMAND lvla_tests "[${tag}]" --warn NoTests)
endforeach()
# Fails when a case carries none of the module tags above (every case must be in a slice).
string(REPLACE ";" "]~[" _not_tags "${LVLA_TEST_TAGS}")
add_test(NAME unit.every_case_tagged
  COMMAND sh -c "untagged=$($<TARGET_FILE:lvla_tests> '~[${_not_tags}]' --list-test-names-only); \
if [ -n \"$untagged\" ]; then echo \"cases without a module tag: $untagged\"; exit 1; fi")

if(LVLA_HAVE_SIM)
  add_subdirectory(sim)
endif()
if(LVLA_BUILD_EXAMPLES)
  add_subdirectory(examples)
endif()
if(TARGET lvla_lifelong)
  add_subdirectory(apps)
endif()
if(TARGET lvla_python)
  add_subdirectory(python)
endif()
if(NOT LVLA_SANITIZE)
  add_subdirectory(docs)
endif()
add_subdirectory(fuzz)

# Installs the package into a temporary prefix and builds a consumer project against it.
if(NOT LVLA_SANITIZE)
  add_test(NAME install.consumer
    COMMAND ${CMAKE_COMMAND}
      -DLVLA_SOURCE_DIR=${PROJECT_SOURCE_DIR}
      -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/install_consumer
      -DCMAKE_GENERATOR=${CMAKE_GENERATOR}
      -DEXPECT_MPI=$<AND:$<BOOL:${LVLA_HAVE_MPI}>,$<BOOL:${LVLA_MPIEXEC}>>
      -DMPIEXEC=${LVLA_MPIEXEC}
      -P ${CMAKE_CURRENT_SOURCE_DIR}/consumer/run_consumer_test.cmake)
endif()
