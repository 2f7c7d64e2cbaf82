# Every example is run here, at the sizes a user would first try (seconds to a minute each).
set(_bin ${PROJECT_BINARY_DIR}/bin)
set(_work ${CMAKE_CURRENT_BINARY_DIR})
add_test(NAME example.lora_linear COMMAND ${_bin}/lora_linear)
add_test(NAME example.train_lora_block COMMAND ${_bin}/train_lora_block --steps 100)
add_test(NAME example.dual_lora_block COMMAND ${_bin}/train_lora_block --adapter dual_lora --steps 100)
if(LVLA_HAVE_SIM)
  add_test(NAME example.sim_collect_demos
    COMMAND sh -c "rm -f demos.hdf5 && ${_bin}/sim_collect_demos --task pick_up_red_cube --num 2 --size 32 --out demos.hdf5 && test -s demos.hdf5"
    WORKING_DIRECTORY ${_work})
  add_test(NAME example.sim_render_rollout
    COMMAND sh -c "rm -rf frames && ${_bin}/sim_render_rollout --task press_button --size 32 --dir frames && test -s frames/frame_00000.png"
    WORKING_DIRECTORY ${_work})
  add_test(NAME example.policy_inference COMMAND ${_bin}/policy_inference --task pick_up_red_cube)
  set_tests_properties(example.policy_inference PROPERTIES PASS_REGULAR_EXPRESSION "act\\(\\): [0-9]+ calls, median")
  add_test(NAME example.lifelong_two_tasks COMMAND ${_bin}/lifelong_two_tasks --demos 2 --steps 20 --episodes 1)
  set_tests_properties(example.lifelong_two_tasks PROPERTIES PASS_REGULAR_EXPRESSION "lifelong_vla: SR [0-9.]+, FOR")
endif()
