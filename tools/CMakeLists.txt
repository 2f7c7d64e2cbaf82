# Diagnostics and probes: why a policy fails (lvla_probe), traces of its episodes (lvla_rollouts),
# linear probes of the frozen features (lvla_position_probe) and of task identity from the gate's context (lvla_gate_probe),
# methods ranked over several result folders (lvla_pool_runs), the experts' success and tracking (sim_expert_eval) and how far
# open_drawer's expert may misjudge x (sim_drawer_tolerance). A probe never adds a field to the
# library's config. Binaries go to <build>/bin.
find_package(CLI11 REQUIRED)
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bin)
foreach(name lvla_probe lvla_rollouts lvla_position_probe lvla_gate_probe lvla_pool_runs)
  add_executable(${name} ${name}.cpp)
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR}/apps)
  target_link_libraries(${name} PRIVATE lvla::lvla lvla::sim CLI11::CLI11 lvla_dev_flags)
endforeach()
foreach(name sim_expert_eval sim_drawer_tolerance)
  add_executable(${name} ${name}.cpp)
  target_link_libraries(${name} PRIVATE lvla::lvla lvla::sim CLI11::CLI11 lvla_dev_flags)
endforeach()
