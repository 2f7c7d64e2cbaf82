# Simulator examples: collect expert demonstrations to HDF5, render an expert rollout,
# measure every expert's success rate (the table in docs/sim.md) or how the arm follows its goals,
# and how far open_drawer's expert may misjudge the drawer's x (sim_drawer_tolerance).
foreach(name sim_collect_demos sim_render_rollout sim_expert_eval sim_drawer_tolerance)
  add_executable(${name} ${name}.cpp)
  target_link_libraries(${name} PRIVATE lvla::sim lvla_dev_flags)
endforeach()

# sim_expert_eval --report tracking: a task's phases listed with their goal offsets and motion,
# and an unknown report refused with the choices.
if(LVLA_BUILD_TESTS)
  add_test(NAME sim.expert_tracking
    COMMAND sh -c "$<TARGET_FILE:sim_expert_eval> --report tracking --episodes 1 --task open_drawer > tracking.md && \
grep -q '^| open_drawer | approach | [0-9]* | ' tracking.md && grep -q '^| open_drawer | pull | [0-9]* | -' tracking.md && \
{ ! $<TARGET_FILE:sim_expert_eval> --report bogus > bogus.log 2>&1; } && grep -q 'report must be success or tracking' bogus.log"
    WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR})
  # sim_drawer_tolerance at biases -2, 0 and +2 cm, one episode: its copy of the library's expert
  # matches it at 0 (checked by the program), that expert fails 2 cm beyond the gap and the contact
  # expert does not; a bad option refused.
  add_test(NAME sim.drawer_tolerance
    COMMAND sh -c "rm -f tolerance.json && $<TARGET_FILE:sim_drawer_tolerance> --episodes 1 --max-bias-mm 20 --points 1 --out tolerance.json > tolerance.md && \
grep -q '^| +0.0 | 1/1 | [0-9.]* | 1/1 |' tolerance.md && grep -q '^| +20.0 | 0/1 | [0-9.]* | 1/1 |' tolerance.md && \
grep -q '\"contact_success\": 1' tolerance.json && \
{ ! $<TARGET_FILE:sim_drawer_tolerance> --points 0 > points.log 2>&1; } && grep -q 'points must be in' points.log"
    WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR})
endif()
