# The LifelongVLA pipeline on the bundled xArm tasks: pretraining of the frozen backbone and the
# lifelong stream experiment. Needs both lvla::lvla and lvla::sim.
find_package(CLI11 REQUIRED)
find_package(Threads REQUIRED)  # lvla_lifelong --jobs runs methods on worker threads
foreach(name lvla_pretrain lvla_lifelong lvla_probe)
  add_executable(${name} ${name}.cpp)
  target_link_libraries(${name} PRIVATE lvla::lvla lvla::sim CLI11::CLI11 Threads::Threads lvla_dev_flags)
endforeach()

# End-to-end smoke test of the two programs (tiny sizes: a few seconds of training and one
# evaluation episode per task), including an interrupted-and-resumed stream and a check that
# --jobs 2 gives byte-identical final policies and results; a wrist-camera backbone and a stream
# with the weight average, its warm-up and the cosine rate decay (--resume refuses another --ema).
if(LVLA_BUILD_TESTS)
  set(_smoke ${CMAKE_CURRENT_BINARY_DIR}/smoke)
  add_test(NAME pipeline.smoke
    COMMAND sh -c "rm -rf '${_smoke}' && \
$<TARGET_FILE:lvla_pretrain> --demos 1 --steps 3 --batch 2 --eval-episodes 0 --out '${_smoke}/backbone.safetensors' && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods lifelong_vla,er,sft --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/run' && \
test -f '${_smoke}/run/tables.md' && test -f '${_smoke}/run/results.csv' && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods lifelong_vla,er,sft --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/run_jobs2' --jobs 2 && \
cmp '${_smoke}/run/results.csv' '${_smoke}/run_jobs2/results.csv' && \
cmp '${_smoke}/run/runs/lifelong_vla_seed0/final_policy.safetensors' '${_smoke}/run_jobs2/runs/lifelong_vla_seed0/final_policy.safetensors' && \
cmp '${_smoke}/run/runs/er_seed0/final_policy.safetensors' '${_smoke}/run_jobs2/runs/er_seed0/final_policy.safetensors' && \
cmp '${_smoke}/run/runs/sft_seed0/final_policy.safetensors' '${_smoke}/run_jobs2/runs/sft_seed0/final_policy.safetensors' && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods lifelong_vla --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/run' --resume --paraphrases | grep -q 'resuming after task 2' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods er --layout wide --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/run' --resume > '${_smoke}/layout.log' 2>&1; } && \
grep -q 'was run with --layout narrow' '${_smoke}/layout.log' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods lifelong_vla --raw-gate-context --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/run' --resume > '${_smoke}/gate.log' 2>&1; } && \
grep -q 'was run without --raw-gate-context' '${_smoke}/gate.log' && \
grep -q gate_alpha '${_smoke}/run/runs/lifelong_vla_seed0/run.json' && \
$<TARGET_FILE:lvla_probe> --backbone '${_smoke}/backbone.safetensors' --demos 1 --heldout 2 --steps 4 --batch 2 --episodes 1 --checkpoints 2 --replan 4,8 --ema 0.9 --ema-warmup --out '${_smoke}/probe.json' && \
grep -q sr_fresh_states '${_smoke}/probe.json' && grep -q open_loop_mismatched_image '${_smoke}/probe.json' && grep -q demo_chunk_replay_success '${_smoke}/probe.json' && \
$<TARGET_FILE:lvla_pretrain> --wrist-camera --demos 1 --steps 2 --batch 2 --eval-episodes 0 --out '${_smoke}/wrist.safetensors' && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 1 --steps 30 --methods er --ema 0.9 --ema-warmup --lr-decay cosine --backbone '${_smoke}/wrist.safetensors' --out '${_smoke}/wrist_run' && \
grep -q '\"lr_decay_steps\": 30' '${_smoke}/wrist_run/runs/er_seed0/run.json' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 1 --steps 30 --methods er --ema 0.9 --ema-warmup --backbone '${_smoke}/wrist.safetensors' --out '${_smoke}/wrist_run' --resume > '${_smoke}/decay.log' 2>&1; } && \
grep -q 'was trained with --lr-decay cosine' '${_smoke}/decay.log' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 1 --methods er --backbone '${_smoke}/wrist.safetensors' --out '${_smoke}/wrist_run' --resume > '${_smoke}/ema.log' 2>&1; } && \
grep -q 'was trained with --ema 0.9 --ema-warmup' '${_smoke}/ema.log' && \
grep -q '\"cameras\": 2' '${_smoke}/wrist.safetensors.json'")
  set_tests_properties(pipeline.smoke PROPERTIES TIMEOUT 600)
endif()
