# Short programs a user learns from, each built here and run by the tests (tests/examples).
# Binaries go to <build>/bin.
find_package(CLI11 REQUIRED)
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bin)
# Learning code only (lvla::lvla).
foreach(name lora_linear train_lora_block)
  add_executable(${name} ${name}.cpp)
  target_link_libraries(${name} PRIVATE lvla::lvla CLI11::CLI11 lvla_dev_flags)
endforeach()
if(LVLA_HAVE_SIM)
  # The simulator alone.
  foreach(name sim_collect_demos sim_render_rollout)
    add_executable(${name} ${name}.cpp)
    target_link_libraries(${name} PRIVATE lvla::sim CLI11::CLI11 lvla_dev_flags)
  endforeach()
  # The policy in the simulator; LVLA_DATA_DIR finds the shipped backbone by default.
  foreach(name policy_inference lifelong_two_tasks)
    add_executable(${name} ${name}.cpp)
    target_compile_definitions(${name} PRIVATE LVLA_DATA_DIR="${PROJECT_SOURCE_DIR}/data")
    target_link_libraries(${name} PRIVATE lvla::lvla lvla::sim CLI11::CLI11 lvla_dev_flags)
  endforeach()
endif()
