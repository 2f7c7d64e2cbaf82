# Simulator examples: collect expert demonstrations to HDF5, render an expert rollout, and
# measure every expert's success rate (the table in docs/sim.md) or how the arm follows its goals.
foreach(name sim_collect_demos sim_render_rollout sim_expert_eval)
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
endif()
