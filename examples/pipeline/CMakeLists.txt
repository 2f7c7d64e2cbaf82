# The LifelongVLA pipeline on the bundled xArm tasks: pretraining of the frozen backbone and the
# lifelong stream experiment. Needs both lvla::lvla and lvla::sim.
find_package(CLI11 REQUIRED)
find_package(Threads REQUIRED)  # lvla_lifelong --jobs runs methods on worker threads
foreach(name lvla_pretrain lvla_lifelong lvla_probe lvla_rollouts lvla_position_probe lvla_waypoint_readout)
  add_executable(${name} ${name}.cpp)
  target_link_libraries(${name} PRIVATE lvla::lvla lvla::sim CLI11::CLI11 Threads::Threads lvla_dev_flags)
endforeach()

# End-to-end smoke test of the two programs (tiny sizes: a few seconds of training and one
# evaluation episode per task), including an interrupted-and-resumed stream and a check that
# --jobs 2 gives byte-identical final policies and results; the folder's tables covering the runs of
# earlier calls with the same settings (another seed) and leaving out those with other settings,
# and --resume refusing another --demos;
# a wrist-camera backbone and a stream
# with the weight average, its warm-up and the cosine rate decay (--resume refuses another --ema);
# --final-eval of finished runs (deterministic, reproducing a temperature-0 stream's last row) and
# its refusals; joint_offline (one training stage, the final row only, resumed without collecting
# its data again, its steps checked), with --train-decoder (recorded, checked on resume, refused
# for methods without that variant);
# lvla_rollouts with temporal ensembling and its traces, a backbone with another patch size, and
# lvla_position_probe's linear probes (one and two cameras, a missing backbone refused); a
# backbone with absolute position actions, a stream on it, and a --resume across frames refused;
# a relative-action backbone whose demonstrations' own chunks, replayed, succeed; --state-noise
# recorded by lvla_pretrain and lvla_lifelong, and a --resume with another refused; waypoint and
# delta_waypoint backbones (their chunks replayed, a stream on each) and lvla_waypoint_readout on
# both, a delta policy refused; --object-loss recorded, its head kept in the learner state, and a
# --resume without it refused; --joint-sampling samples recorded, a --resume without it and a
# method without Joint's data refused; lvla_rollouts with --binary-gripper and --inference-steps
# recorded; --object-loss-decay and --lr-lora recorded, a --resume without them refused, the decay
# refused without --lr-decay cosine, --lr-lora refused where no method uses it.
# The plot is drawn (where gnuplot is installed) and no temporary file is left in the results folder.
# pipeline.state_layouts (below): backbones with the velocity, the gripper-only and the gripper-and-height
# states, end to end.
if(LVLA_BUILD_TESTS)
  set(_smoke ${CMAKE_CURRENT_BINARY_DIR}/smoke)
  add_test(NAME pipeline.smoke
    COMMAND sh -c "rm -rf '${_smoke}' && \
$<TARGET_FILE:lvla_pretrain> --demos 1 --steps 3 --batch 2 --eval-episodes 0 --out '${_smoke}/backbone.safetensors' && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods lifelong_vla,er,sft --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/run' && \
test -f '${_smoke}/run/tables.md' && test -f '${_smoke}/run/results.csv' && \
{ ! command -v gnuplot > /dev/null || test -s '${_smoke}/run/process.png'; } && ! ls -a '${_smoke}/run' | grep -q '[.]tmp' && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods lifelong_vla,er,sft --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/run_jobs2' --jobs 2 && \
cmp '${_smoke}/run/results.csv' '${_smoke}/run_jobs2/results.csv' && \
cmp '${_smoke}/run/runs/lifelong_vla_seed0/final_policy.safetensors' '${_smoke}/run_jobs2/runs/lifelong_vla_seed0/final_policy.safetensors' && \
cmp '${_smoke}/run/runs/er_seed0/final_policy.safetensors' '${_smoke}/run_jobs2/runs/er_seed0/final_policy.safetensors' && \
cmp '${_smoke}/run/runs/sft_seed0/final_policy.safetensors' '${_smoke}/run_jobs2/runs/sft_seed0/final_policy.safetensors' && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods sft --seeds 1 --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/run' > '${_smoke}/seed1.log' && \
grep -q 'also cover 3 earlier run(s) .* lifelong_vla_seed0, sft_seed0' '${_smoke}/seed1.log' && grep -c '^sft,' '${_smoke}/run/results.csv' | grep -qx 2 && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods sft --seeds 2 --eval-episodes 2 --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/run' > '${_smoke}/seed2.log' && \
grep -q 'left out of the tables: .*sft_seed1 (--eval-episodes 1 (this call: 2))' '${_smoke}/seed2.log' && grep -c '^sft,' '${_smoke}/run/results.csv' | grep -qx 1 && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods er --demos 3 --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/run' --resume > '${_smoke}/demos.log' 2>&1; } && \
grep -q 'was run with --demos 2 (this call: 3); pass the same or another --out' '${_smoke}/demos.log' && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods lifelong_vla --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/run' --resume --paraphrases | grep -q 'resuming after task 2' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods er --layout wide --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/run' --resume > '${_smoke}/layout.log' 2>&1; } && \
grep -q 'was run with --layout narrow' '${_smoke}/layout.log' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods er --expert-approach smooth --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/run' --resume > '${_smoke}/approach.log' 2>&1; } && \
grep -q 'was run with --expert-approach fast (this call: smooth)' '${_smoke}/approach.log' && \
grep -q '\"expert_approach\": \"fast\"' '${_smoke}/run/runs/er_seed0/run.json' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods er --drawer-approach contact --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/run' --resume > '${_smoke}/drawer.log' 2>&1; } && \
grep -q 'was run with --drawer-approach gap (this call: contact)' '${_smoke}/drawer.log' && \
grep -q '\"drawer_approach\": \"gap\"' '${_smoke}/run/runs/er_seed0/run.json' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods lifelong_vla --raw-gate-context --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/run' --resume > '${_smoke}/gate.log' 2>&1; } && \
grep -q 'was run with --raw-gate-context false (this call: true)' '${_smoke}/gate.log' && \
grep -q gate_alpha '${_smoke}/run/runs/lifelong_vla_seed0/run.json' && \
$<TARGET_FILE:lvla_probe> --backbone '${_smoke}/backbone.safetensors' --demos 1 --heldout 2 --steps 4 --batch 2 --episodes 1 --checkpoints 2 --replan 4,8 --ema 0.9 --ema-warmup --out '${_smoke}/probe.json' && \
grep -q sr_fresh_states '${_smoke}/probe.json' && grep -q open_loop_mismatched_image '${_smoke}/probe.json' && grep -q demo_chunk_replay_success '${_smoke}/probe.json' && \
$<TARGET_FILE:lvla_pretrain> --wrist-camera --demos 1 --steps 2 --batch 2 --eval-episodes 0 --out '${_smoke}/wrist.safetensors' && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 1 --steps 30 --methods er --ema 0.9 --ema-warmup --lr-decay cosine --temperature 0 --backbone '${_smoke}/wrist.safetensors' --out '${_smoke}/wrist_run' && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 1 --steps 30 --methods er --ema 0.9 --ema-warmup --lr-decay cosine --temperature 0 --backbone '${_smoke}/wrist.safetensors' --out '${_smoke}/wrist_run' --final-eval | grep -q 'reproduces its last evaluation' && \
grep -q '\"lr_decay_steps\": 30' '${_smoke}/wrist_run/runs/er_seed0/run.json' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 1 --steps 30 --methods er --ema 0.9 --ema-warmup --temperature 0 --backbone '${_smoke}/wrist.safetensors' --out '${_smoke}/wrist_run' --resume > '${_smoke}/decay.log' 2>&1; } && \
grep -q 'was run with --lr-decay cosine --lr-floor 0.1 (this call: none)' '${_smoke}/decay.log' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 1 --steps 30 --methods er --lr-decay cosine --temperature 0 --backbone '${_smoke}/wrist.safetensors' --out '${_smoke}/wrist_run' --resume > '${_smoke}/ema.log' 2>&1; } && \
grep -q 'was run with --ema 0.9 (this call: 0)' '${_smoke}/ema.log' && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods er,sft --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/run' --final-eval --temperature 0.5 --replan 8 --eval-episodes 2 && \
test -f '${_smoke}/run/final_eval_temperature0.5_replan8_episodes2.md' && \
grep -v eval_seconds '${_smoke}/run/runs/er_seed0/final_eval/temperature0.5_replan8_episodes2.json' > '${_smoke}/final_eval_first.json' && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods er --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/run' --final-eval --temperature 0.5 --replan 8 --eval-episodes 2 && \
grep -v eval_seconds '${_smoke}/run/runs/er_seed0/final_eval/temperature0.5_replan8_episodes2.json' > '${_smoke}/final_eval_second.json' && \
cmp '${_smoke}/final_eval_first.json' '${_smoke}/final_eval_second.json' && \
grep -q '\"replan\": 8' '${_smoke}/final_eval_first.json' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods er --temperature 0.5 --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/run' --resume > '${_smoke}/temp.log' 2>&1; } && \
grep -q 'or --final-eval to evaluate' '${_smoke}/temp.log' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods er --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/none' --final-eval > '${_smoke}/none.log' 2>&1; } && \
grep -q 'results directory .*none. not found' '${_smoke}/none.log' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods er --replan 9 --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/run' --final-eval > '${_smoke}/replan.log' 2>&1; } && \
grep -q 'chunks of 8 actions' '${_smoke}/replan.log' && \
$<TARGET_FILE:lvla_rollouts> --policy '${_smoke}/run/runs/er_seed0/final_policy.safetensors' --tasks open_drawer,press_button --episodes 1 --ensemble 0.1 --verbose --out '${_smoke}/rollouts.json' && \
grep -q grasped_not_lifted '${_smoke}/rollouts.json' && grep -q '\"ensemble\": 0.1' '${_smoke}/rollouts.json' && \
$<TARGET_FILE:lvla_rollouts> --policy '${_smoke}/wrist.safetensors' --tasks pick_up_red_cube --first-seed 3 --episodes 1 --replan 8 --binary-gripper --inference-steps 3 --out '${_smoke}/rollouts_wrist.json' && \
grep -q '\"seed\": 3' '${_smoke}/rollouts_wrist.json' && grep -q '\"binary_gripper\": true' '${_smoke}/rollouts_wrist.json' && \
grep -q '\"inference_steps\": 3' '${_smoke}/rollouts_wrist.json' && \
{ ! $<TARGET_FILE:lvla_rollouts> --policy '${_smoke}/backbone.safetensors' --tasks pick_up_red_cube --out '${_smoke}/r.json' > '${_smoke}/rollouts_seed.log' 2>&1; } && \
grep -q 'pass --first-seed' '${_smoke}/rollouts_seed.log' && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods joint_offline,joint --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/offline' > '${_smoke}/offline.log' && \
grep -q 'joint_offline seed 0. all 2 tasks .*step   20/20' '${_smoke}/offline.log' && \
grep -q '\"steps_per_stage\": 20' '${_smoke}/offline/runs/joint_offline_seed0/run.json' && \
grep -q '\"FOR\": null' '${_smoke}/offline/runs/joint_offline_seed0/run.json' && \
grep -q '^| joint_offline | - | - |' '${_smoke}/offline/tables.md' && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods joint_offline --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/offline' --resume > '${_smoke}/offline_resume.log' && \
grep -q 'resuming after task 2' '${_smoke}/offline_resume.log' && ! grep -q 'collected' '${_smoke}/offline_resume.log' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods joint_offline --offline-steps 7 --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/offline' --resume > '${_smoke}/offline_steps.log' 2>&1; } && \
grep -q 'was run with steps per stage 20 (this call: 7)' '${_smoke}/offline_steps.log' && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods joint_offline --train-decoder --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/offline_dec' > '${_smoke}/offline_dec.log' && \
grep -q '\"train_decoder\": true' '${_smoke}/offline_dec/runs/joint_offline_seed0/run.json' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods joint_offline --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/offline_dec' --resume > '${_smoke}/offline_dec_resume.log' 2>&1; } && \
grep -q 'was run with --train-decoder true (this call: false)' '${_smoke}/offline_dec_resume.log' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --methods er --train-decoder --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/er_dec' > '${_smoke}/er_dec.log' 2>&1; } && \
grep -q 'er has no such variant' '${_smoke}/er_dec.log' && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods joint_offline,er --object-loss 0.5 --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/objects' > '${_smoke}/objects.log' && \
grep -q 'objects [0-9][.][0-9]' '${_smoke}/objects.log' && grep -q '\"object_loss\": 0.5' '${_smoke}/objects/runs/joint_offline_seed0/run.json' && \
test -f '${_smoke}/objects/runs/er_seed0/state/aux_head.safetensors' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods er --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/objects' --resume > '${_smoke}/objects_resume.log' 2>&1; } && \
grep -q 'was run with --object-loss 0.5 (this call: 0)' '${_smoke}/objects_resume.log' && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --steps 30 --methods er --object-loss 0.5 --object-loss-decay --lr-decay cosine --lr-lora 2e-3 --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/objects_decay' && \
grep -q '\"object_loss_decay\": true' '${_smoke}/objects_decay/runs/er_seed0/run.json' && grep -q '\"lr_lora\": 0.002' '${_smoke}/objects_decay/runs/er_seed0/run.json' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --steps 30 --methods er --object-loss 0.5 --lr-decay cosine --lr-lora 2e-3 --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/objects_decay' --resume > '${_smoke}/objects_decay_resume.log' 2>&1; } && \
grep -q 'was run with --object-loss-decay true (this call: false)' '${_smoke}/objects_decay_resume.log' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --steps 30 --methods er --object-loss 0.5 --object-loss-decay --lr-decay cosine --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/objects_decay' --resume > '${_smoke}/lr_lora_resume.log' 2>&1; } && \
grep -q 'was run with --lr-lora 0.002 (this call: 0.001)' '${_smoke}/lr_lora_resume.log' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --methods er --object-loss 0.5 --object-loss-decay --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/objects_nodecay' > '${_smoke}/objects_nodecay.log' 2>&1; } && \
grep -q 'pass --lr-decay cosine too' '${_smoke}/objects_nodecay.log' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --methods lifelong_vla --lr-lora 2e-3 --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/lr_lora_dual' > '${_smoke}/lr_lora_dual.log' 2>&1; } && \
grep -q 'trains none: the dual pathways' '${_smoke}/lr_lora_dual.log' && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods joint_offline --joint-sampling samples --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/union' > '${_smoke}/union.log' && \
grep -q 'union of the tasks' '${_smoke}/union.log' && grep -q '\"joint_sampling\": \"samples\"' '${_smoke}/union/runs/joint_offline_seed0/run.json' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods joint_offline --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/union' --resume > '${_smoke}/union_resume.log' 2>&1; } && \
grep -q 'was run with --joint-sampling samples (this call: tasks)' '${_smoke}/union_resume.log' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --methods er --joint-sampling samples --backbone '${_smoke}/backbone.safetensors' --out '${_smoke}/union_er' > '${_smoke}/union_er.log' 2>&1; } && \
grep -q 'has none: add joint or joint_offline' '${_smoke}/union_er.log' && \
$<TARGET_FILE:lvla_pretrain> --image-size 32 --patch 16 --demos 1 --steps 2 --batch 2 --eval-episodes 1 --expert-approach smooth --drawer-approach contact --action-frame absolute --out '${_smoke}/patch16.safetensors' && \
grep -q '\"patch\": 16' '${_smoke}/patch16.safetensors.json' && grep -q '\"expert_approach\": \"smooth\"' '${_smoke}/patch16.safetensors.json' && grep -q '\"drawer_approach\": \"contact\"' '${_smoke}/patch16.safetensors.json' && \
grep -q '\"action_frame\": \"absolute\"' '${_smoke}/patch16.safetensors.json' && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 1 --methods er --state-noise 0.25 --backbone '${_smoke}/patch16.safetensors' --out '${_smoke}/absolute' > '${_smoke}/absolute.log' && \
grep -q 'absolute actions' '${_smoke}/absolute.log' && \
grep -q '\"action_frame\": \"absolute\"' '${_smoke}/absolute/runs/er_seed0/run.json' && \
grep -q '\"state_noise\": 0.25' '${_smoke}/absolute/runs/er_seed0/run.json' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 1 --methods er --backbone '${_smoke}/patch16.safetensors' --out '${_smoke}/absolute' --resume > '${_smoke}/state_noise.log' 2>&1; } && \
grep -q 'was run with --state-noise 0.25 (this call: 0)' '${_smoke}/state_noise.log' && \
grep -q '\"action_frame\": \"delta\"' '${_smoke}/run/runs/er_seed0/run.json' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods er --backbone '${_smoke}/patch16.safetensors' --out '${_smoke}/run' --resume > '${_smoke}/frame.log' 2>&1; } && \
grep -q 'action frame delta (this call: absolute)' '${_smoke}/frame.log' && \
$<TARGET_FILE:lvla_pretrain> --image-size 32 --patch 16 --demos 1 --steps 2 --batch 2 --eval-episodes 0 --action-frame relative --state-noise 0.1 --out '${_smoke}/relative.safetensors' && \
grep -q '\"state_noise\": 0.1' '${_smoke}/relative.safetensors.json' && \
$<TARGET_FILE:lvla_probe> --backbone '${_smoke}/relative.safetensors' --task stack_green_on_red --demos 2 --heldout 2 --steps 2 --batch 2 --episodes 1 --checkpoints 1 --out '${_smoke}/probe_relative.json' && \
grep -q '\"demo_chunk_replay_success\": 1.0' '${_smoke}/probe_relative.json' && \
for f in waypoint delta_waypoint; do \
$<TARGET_FILE:lvla_pretrain> --image-size 32 --patch 16 --demos 1 --steps 2 --batch 2 --eval-episodes 0 --action-frame $f --out '${_smoke}/'$f.safetensors && \
grep -q '\"action_frame\": \"'$f'\"' '${_smoke}/'$f.safetensors.json && \
$<TARGET_FILE:lvla_probe> --backbone '${_smoke}/'$f.safetensors --task put_red_cube_in_drawer_and_close --demos 2 --heldout 2 --steps 2 --batch 2 --episodes 1 --checkpoints 1 --out '${_smoke}/probe_'$f.json && \
grep -q '\"demo_chunk_replay_success\": 1.0' '${_smoke}/probe_'$f.json && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 1 --methods er --backbone '${_smoke}/'$f.safetensors --out '${_smoke}/'$f'_run' > '${_smoke}/'$f.log && \
grep -q \"^lvla_lifelong: .* $f actions\" '${_smoke}/'$f.log && grep -q '\"action_frame\": \"'$f'\"' '${_smoke}/'$f'_run/runs/er_seed0/run.json' || exit 1; \
done && \
$<TARGET_FILE:lvla_waypoint_readout> --policy '${_smoke}/delta_waypoint_run/runs/er_seed0/final_policy.safetensors' --demos 2 --steps 0,3 --stream-seed 0 --tasks put_red_cube_in_basket --out '${_smoke}/readout.json' && \
grep -q '\"slope_x\"' '${_smoke}/readout.json' && grep -q '\"first_seed\": 0' '${_smoke}/readout.json' && \
$<TARGET_FILE:lvla_waypoint_readout> --policy '${_smoke}/waypoint.safetensors' --demos 2 --steps 1 --pretrain-seed 3 --tasks pick_up_blue_cube --out '${_smoke}/readout_wp.json' && \
grep -q '\"first_seed\": 301000' '${_smoke}/readout_wp.json' && grep -q '\"label_sd_x_cm\"' '${_smoke}/readout_wp.json' && \
{ ! $<TARGET_FILE:lvla_waypoint_readout> --policy '${_smoke}/backbone.safetensors' --out '${_smoke}/r.json' > '${_smoke}/readout_delta.log' 2>&1; } && \
grep -q 'carry no waypoint' '${_smoke}/readout_delta.log' && \
{ ! $<TARGET_FILE:lvla_waypoint_readout> --policy '${_smoke}/waypoint.safetensors' --steps 1,a --out '${_smoke}/r.json' > '${_smoke}/readout_steps.log' 2>&1; } && \
grep -q 'steps: expected comma-separated integers >= 0' '${_smoke}/readout_steps.log' && \
$<TARGET_FILE:lvla_position_probe> --backbone '${_smoke}/patch16.safetensors' --tasks pick_up_red_cube,open_drawer --states 10 --expert-steps 2 --out '${_smoke}/position_probe.json' && \
grep -q '\"mean_cubes_rmse_xy_cm\"' '${_smoke}/position_probe.json' && grep -q '\"random_h_pre_tokens\"' '${_smoke}/position_probe.json' && \
$<TARGET_FILE:lvla_position_probe> --backbone '${_smoke}/wrist.safetensors' --tasks pick_up_red_cube --states 10 --out '${_smoke}/position_probe_wrist.json' && \
{ ! $<TARGET_FILE:lvla_position_probe> --backbone '${_smoke}/missing.safetensors' --out '${_smoke}/p.json' > '${_smoke}/probe_missing.log' 2>&1; } && \
grep -q 'run lvla_pretrain first' '${_smoke}/probe_missing.log' && \
grep -q '\"cameras\": 2' '${_smoke}/wrist.safetensors.json'")
  set_tests_properties(pipeline.smoke PROPERTIES TIMEOUT 600)

  # A backbone whose robot state holds the velocities (lvla_pretrain --state velocity): the state
  # recorded in its report, a stream on it recording it in run.json, its final policy rolled out,
  # and a --resume of that stream on a pose backbone refused; a stream on a gripper-only backbone,
  # and streams on it whose object loss regresses the TCP's position too (--object-loss-targets
  # objects_tcp: a head of 13 targets, recorded, a --resume with the objects alone refused) or
  # alone (tcp: 3), and the targets refused without the loss.
  set(_vel ${CMAKE_CURRENT_BINARY_DIR}/state_layouts)
  add_test(NAME pipeline.state_layouts
    COMMAND sh -c "rm -rf '${_vel}' && \
$<TARGET_FILE:lvla_pretrain> --state velocity --demos 1 --steps 3 --batch 2 --eval-episodes 1 --out '${_vel}/velocity.safetensors' && \
grep -q '\"state\": \"velocity\"' '${_vel}/velocity.safetensors.json' && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 1 --methods er --backbone '${_vel}/velocity.safetensors' --out '${_vel}/run' > '${_vel}/run.log' && \
grep -q '^lvla_lifelong: .* velocity state' '${_vel}/run.log' && grep -q '\"state\": \"velocity\"' '${_vel}/run/runs/er_seed0/run.json' && \
$<TARGET_FILE:lvla_rollouts> --policy '${_vel}/run/runs/er_seed0/final_policy.safetensors' --tasks pick_up_red_cube --first-seed 3 --episodes 1 --out '${_vel}/rollouts.json' && \
grep -q '\"seed\": 3' '${_vel}/rollouts.json' && \
$<TARGET_FILE:lvla_pretrain> --demos 1 --steps 2 --batch 2 --eval-episodes 0 --out '${_vel}/pose.safetensors' && \
grep -q '\"state\": \"pose\"' '${_vel}/pose.safetensors.json' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 1 --methods er --backbone '${_vel}/pose.safetensors' --out '${_vel}/run' --resume > '${_vel}/resume.log' 2>&1; } && \
grep -q 'robot state velocity (this call: pose)' '${_vel}/resume.log' && \
$<TARGET_FILE:lvla_pretrain> --state gripper --demos 1 --steps 2 --batch 2 --eval-episodes 0 --out '${_vel}/gripper.safetensors' && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 1 --methods joint_offline --backbone '${_vel}/gripper.safetensors' --out '${_vel}/gripper_run' > '${_vel}/gripper_run.log' && \
grep -q '^lvla_lifelong: .* gripper state' '${_vel}/gripper_run.log' && grep -q '\"state\": \"gripper\"' '${_vel}/gripper_run/runs/joint_offline_seed0/run.json' && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods er --object-loss 0.5 --object-loss-targets objects_tcp --backbone '${_vel}/gripper.safetensors' --out '${_vel}/tcp_run' > '${_vel}/tcp_run.log' && \
grep -q '\"object_loss_targets\": \"objects_tcp\"' '${_vel}/tcp_run/runs/er_seed0/run.json' && \
grep -a -q '\"shape\":\\[13,' '${_vel}/tcp_run/runs/er_seed0/state/aux_head.safetensors' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 2 --methods er --object-loss 0.5 --backbone '${_vel}/gripper.safetensors' --out '${_vel}/tcp_run' --resume > '${_vel}/tcp_resume.log' 2>&1; } && \
grep -q 'was run with --object-loss-targets objects_tcp (this call: objects)' '${_vel}/tcp_resume.log' && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 1 --methods er --object-loss 0.5 --object-loss-targets tcp --backbone '${_vel}/gripper.safetensors' --out '${_vel}/tcp_only' > '${_vel}/tcp_only.log' && \
grep -q ' tcp [0-9][.][0-9]' '${_vel}/tcp_only.log' && grep -q ' objects_tcp [0-9][.][0-9]' '${_vel}/tcp_run.log' && \
grep -a -q '\"shape\":\\[3,' '${_vel}/tcp_only/runs/er_seed0/state/aux_head.safetensors' && \
{ ! $<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 1 --methods er --object-loss-targets tcp --backbone '${_vel}/gripper.safetensors' --out '${_vel}/tcp_noweight' > '${_vel}/tcp_noweight.log' 2>&1; } && \
grep -q 'object-loss-targets sets what the object loss regresses: pass --object-loss W' '${_vel}/tcp_noweight.log' && \
$<TARGET_FILE:lvla_pretrain> --state gripper_height --demos 1 --steps 2 --batch 2 --eval-episodes 1 --out '${_vel}/gripper_height.safetensors' && \
grep -q '\"state\": \"gripper_height\"' '${_vel}/gripper_height.safetensors.json' && \
$<TARGET_FILE:lvla_lifelong> --preset tiny --tasks 1 --methods er --backbone '${_vel}/gripper_height.safetensors' --out '${_vel}/gripper_height_run' > '${_vel}/gripper_height_run.log' && \
grep -q '^lvla_lifelong: .* gripper_height state' '${_vel}/gripper_height_run.log' && grep -q '\"state\": \"gripper_height\"' '${_vel}/gripper_height_run/runs/er_seed0/run.json'")
  set_tests_properties(pipeline.state_layouts PROPERTIES TIMEOUT 300)
endif()
