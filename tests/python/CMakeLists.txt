# The Python module's tests (pytest, Debian's python3-pytest), one ctest entry per test file so
# that `ctest -j2` spreads them, the examples/python programs, and an install of the module into a
# staging folder that is then imported. PYTHONPATH points at the module in this build tree.
add_executable(policy_chunk_ref policy_chunk_ref.cpp)
target_link_libraries(policy_chunk_ref PRIVATE lvla::lvla lvla::sim lvla_dev_flags)

set(_pyenv
  "PYTHONPATH=${PROJECT_BINARY_DIR}/python"
  "PYTHONDONTWRITEBYTECODE=1"
  "OMP_NUM_THREADS=1"
  "OMP_WAIT_POLICY=PASSIVE"  # threads that sleep when idle: a 2-thread case on a busy machine stays fast
  "LVLA_DATA_DIR=${PROJECT_SOURCE_DIR}/data"
  "LVLA_CHUNK_REF=$<TARGET_FILE:policy_chunk_ref>")
execute_process(COMMAND "${Python3_EXECUTABLE}" -c "import pytest" RESULT_VARIABLE _no_pytest OUTPUT_QUIET ERROR_QUIET)
if(_no_pytest)
  message(STATUS "lvla: pytest not found for ${Python3_EXECUTABLE} (python3-pytest): the Python tests are skipped")
else()
  foreach(_f sim policy lora lifelong)
    add_test(NAME python.${_f}
      COMMAND "${Python3_EXECUTABLE}" -m pytest -q -p no:cacheprovider ${CMAKE_CURRENT_SOURCE_DIR}/test_${_f}.py
      WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR})
    set_tests_properties(python.${_f} PROPERTIES ENVIRONMENT "${_pyenv}" TIMEOUT 900)
  endforeach()
  # the type stubs against the module: mypy's stubtest (Debian's python3-mypy, which
  # scripts/test.sh installs)
  execute_process(COMMAND "${Python3_EXECUTABLE}" -c "import mypy.stubtest" RESULT_VARIABLE _no_mypy OUTPUT_QUIET ERROR_QUIET)
  if(_no_mypy)
    message(STATUS "lvla: mypy not found for ${Python3_EXECUTABLE} (python3-mypy): the stub test is skipped")
  else()
    add_test(NAME python.stubs
      COMMAND "${Python3_EXECUTABLE}" -m pytest -q -p no:cacheprovider ${CMAKE_CURRENT_SOURCE_DIR}/test_stubs.py
      WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR})
    set_tests_properties(python.stubs PROPERTIES ENVIRONMENT "${_pyenv}" TIMEOUT 900)
  endif()
endif()

set(_ex ${PROJECT_SOURCE_DIR}/examples/python)
add_test(NAME python.example.rollout COMMAND "${Python3_EXECUTABLE}" ${_ex}/rollout.py --task pick_up_red_cube --seed 0)
set_tests_properties(python.example.rollout PROPERTIES PASS_REGULAR_EXPRESSION "rollout: pick_up_red_cube seed 0: (success|failure) after [0-9]+ steps")
add_test(NAME python.example.peft_roundtrip COMMAND "${Python3_EXECUTABLE}" ${_ex}/peft_roundtrip.py --out ${CMAKE_CURRENT_BINARY_DIR}/adapter.safetensors)
set_tests_properties(python.example.peft_roundtrip PROPERTIES PASS_REGULAR_EXPRESSION "peft_roundtrip: [0-9]+ tensors in PEFT's names, reloaded bit for bit")
add_test(NAME python.example.short_stream COMMAND "${Python3_EXECUTABLE}" ${_ex}/short_stream.py --tasks 2)
set_tests_properties(python.example.short_stream PROPERTIES PASS_REGULAR_EXPRESSION "short_stream: er SR [0-9.]+ %, FOR")
set_tests_properties(python.example.rollout python.example.peft_roundtrip python.example.short_stream
  PROPERTIES ENVIRONMENT "${_pyenv}" TIMEOUT 600)

# run_stream against lvla_lifelong itself (when the apps are built): the same stream from both.
if(TARGET lvla_lifelong)
  add_test(NAME python.stream_matches_lvla_lifelong
    COMMAND "${Python3_EXECUTABLE}" ${CMAKE_CURRENT_SOURCE_DIR}/stream_matches_cli.py $<TARGET_FILE:lvla_lifelong>
            ${PROJECT_SOURCE_DIR}/data/backbone.safetensors ${CMAKE_CURRENT_BINARY_DIR}/stream_matches_cli)
  set_tests_properties(python.stream_matches_lvla_lifelong PROPERTIES ENVIRONMENT "${_pyenv}" TIMEOUT 600
    PASS_REGULAR_EXPRESSION "byte-identical final policies")
endif()

# `cmake --install` of the module (component python) into a staging folder (DESTDIR), imported
# from there with nothing else on the path.
add_test(NAME python.install
  COMMAND sh -c "rm -rf stage && DESTDIR=$PWD/stage \"${CMAKE_COMMAND}\" --install \"${PROJECT_BINARY_DIR}\" --component python > install.log && \
PYTHONPATH=\"$PWD/stage${LVLA_PYTHON_INSTALL_DIR}\" \"${Python3_EXECUTABLE}\" -c 'import lvla, os; assert os.path.realpath(lvla.__file__).startswith(os.path.realpath(\"stage\")), lvla.__file__; assert os.path.isfile(os.path.join(os.path.dirname(lvla.__file__), \"lvla-stubs\", \"__init__.pyi\")), \"no stubs\"; print(\"installed\", lvla.__file__, lvla.sim.task_names()[0])'"
  WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR})
set_tests_properties(python.install PROPERTIES PASS_REGULAR_EXPRESSION "installed .*put_red_cube_in_basket")
