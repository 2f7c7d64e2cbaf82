#!/usr/bin/env bash
# End-to-end checks of lvla_pretrain, lvla_lifelong and the tools at tiny sizes (a few seconds of training, one evaluation episode per task).
# Usage: pipeline_smoke.sh BIN_DIR WORK_DIR [CHECK...]  (no CHECK: all, in order; later checks use earlier outputs).
# Each check is one function; a failure names it. Run from CTest (tests/apps/CMakeLists.txt).
set -u
BIN=$1; W=$2; shift 2
SRC=$(cd "$(dirname "$0")/../.." && pwd)

# lvla_pretrain writes a backbone
pretrain_backbone() {
  "$BIN/lvla_pretrain" --demos 1 --steps 3 --batch 2 --eval-episodes 0 --out "$W/backbone.safetensors"
}

# a stream of three methods writes its tables, its results and its plot, and leaves no temporary file
stream_tables() {
  "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods lifelong_vla,er,sft --backbone "$W/backbone.safetensors" --out "$W/run" &&
  test -f "$W/run/tables.md" && test -f "$W/run/results.csv" &&
  { ! command -v gnuplot > /dev/null || test -s "$W/run/process.png"; } && ! ls -a "$W/run" | grep -q '[.]tmp'
}

# --jobs 2 gives byte-identical results and final policies
jobs2_identical() {
  "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods lifelong_vla,er,sft --backbone "$W/backbone.safetensors" --out "$W/run_jobs2" --jobs 2 &&
  cmp "$W/run/results.csv" "$W/run_jobs2/results.csv" &&
  cmp "$W/run/runs/lifelong_vla_seed0/final_policy.safetensors" "$W/run_jobs2/runs/lifelong_vla_seed0/final_policy.safetensors" &&
  cmp "$W/run/runs/er_seed0/final_policy.safetensors" "$W/run_jobs2/runs/er_seed0/final_policy.safetensors" &&
  cmp "$W/run/runs/sft_seed0/final_policy.safetensors" "$W/run_jobs2/runs/sft_seed0/final_policy.safetensors"
}

# --threads 2 with the episodes evaluated one after another gives the same bytes as the default
# run (OMP_NUM_THREADS=1 under ctest; 16 episodes in lock-step)
threads_eval_batch_identical() {
  "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods lifelong_vla,er --backbone "$W/backbone.safetensors" --out "$W/run_threads2" \
    --threads 2 --eval-batch 1 > "$W/threads2.log" &&
  grep -q "2 threads per run" "$W/threads2.log" &&
  cmp "$W/run/runs/lifelong_vla_seed0/final_policy.safetensors" "$W/run_threads2/runs/lifelong_vla_seed0/final_policy.safetensors" &&
  cmp "$W/run/runs/er_seed0/final_policy.safetensors" "$W/run_threads2/runs/er_seed0/final_policy.safetensors" &&
  diff <(sed -e '/"train_seconds": \[/,/\]/d' -e '/"eval_seconds": \[/,/\]/d' "$W/run/runs/er_seed0/run.json") \
       <(sed -e '/"train_seconds": \[/,/\]/d' -e '/"eval_seconds": \[/,/\]/d' "$W/run_threads2/runs/er_seed0/run.json") &&
  { ! "$BIN/lvla_lifelong" --threads 0 --out "$W/run_threads0" > "$W/threads0.log" 2>&1; } && grep -q -- "--threads" "$W/threads0.log"
}

# a later seed's call covers the folder's earlier runs with the same settings
tables_cover_earlier_seeds() {
  "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods sft --seeds 1 --backbone "$W/backbone.safetensors" --out "$W/run" > "$W/seed1.log" &&
  grep -q 'also cover 3 other run(s) .* lifelong_vla_seed0, sft_seed0' "$W/seed1.log" && grep -c '^sft,' "$W/run/results.csv" | grep -qx 2 &&
  # --seeds also takes a comma-separated list, and refuses a seed given twice
  "$BIN/lvla_lifelong" --preset tiny --tasks 1 --methods sft --seeds 0,1 --backbone "$W/backbone.safetensors" --out "$W/seeds_comma" > /dev/null &&
  [ -f "$W/seeds_comma/runs/sft_seed0/run.json" ] && [ -f "$W/seeds_comma/runs/sft_seed1/run.json" ] &&
  { ! "$BIN/lvla_lifelong" --preset tiny --tasks 1 --methods sft --seeds 0,0 --out "$W/seeds_twice" > "$W/seeds_twice.log" 2>&1; } &&
  grep -q 'give each seed once' "$W/seeds_twice.log"
}

# runs with other settings are left out of the tables, and say why
tables_leave_out_other_settings() {
  "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods sft --seeds 2 --eval-episodes 2 --backbone "$W/backbone.safetensors" --out "$W/run" > "$W/seed2.log" &&
  grep -q 'left out of the tables: .*sft_seed1 (--eval-episodes 1 (this call: 2))' "$W/seed2.log" && grep -c '^sft,' "$W/run/results.csv" | grep -qx 1
}

# --resume refuses another --demos
resume_refuses_other_demos() {
  { ! "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods er --demos 3 --backbone "$W/backbone.safetensors" --out "$W/run" --resume > "$W/demos.log" 2>&1; } &&
  grep -q 'was run with --demos 2 (this call: 3); pass the same or another --out' "$W/demos.log"
}

# --resume of a finished run (with --paraphrases) resumes after the last task
resume_finished_run() {
  "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods lifelong_vla --backbone "$W/backbone.safetensors" --out "$W/run" --resume --paraphrases | grep -q 'resuming after task 2'
}

# --resume refuses another --layout
resume_refuses_other_layout() {
  { ! "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods er --layout wide --backbone "$W/backbone.safetensors" --out "$W/run" --resume > "$W/layout.log" 2>&1; } &&
  grep -q 'was run with --layout narrow' "$W/layout.log"
}

# a retired setting still tells runs apart: a run.json that recorded another value of one is refused
resume_refuses_retired_setting() {
  grep -q '"state_noise": 0.0' "$W/run/runs/er_seed0/run.json" && grep -q '"action_frame": "delta"' "$W/run/runs/er_seed0/run.json" &&
  cp -r "$W/run" "$W/retired" &&
  sed -i 's/"state_noise": 0.0/"state_noise": 0.25/' "$W/retired/runs/er_seed0/run.json" &&
  { ! "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods er --backbone "$W/backbone.safetensors" --out "$W/retired" --resume > "$W/retired.log" 2>&1; } &&
  grep -q 'was run with --state-noise 0.25 (this call: 0) (retired' "$W/retired.log"
}

# --resume refuses another --drawer-approach; run.json records it
resume_refuses_other_drawer() {
  { ! "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods er --drawer-approach contact --backbone "$W/backbone.safetensors" --out "$W/run" --resume > "$W/drawer.log" 2>&1; } &&
  grep -q 'was run with --drawer-approach gap (this call: contact)' "$W/drawer.log" &&
  grep -q '"drawer_approach": "gap"' "$W/run/runs/er_seed0/run.json"
}

# a dual-LoRA run records the gate's alpha per task and its standardised context
gate_record() {
  grep -q gate_alpha "$W/run/runs/lifelong_vla_seed0/run.json" &&
  grep -q '"gate_context": "standardised"' "$W/run/runs/lifelong_vla_seed0/run.json"
}

# lvla_probe writes its fit, open-loop and replay readings
probe() {
  "$BIN/lvla_probe" --backbone "$W/backbone.safetensors" --demos 1 --heldout 2 --steps 4 --batch 2 --episodes 1 --checkpoints 2 --replan 4,8 --ema 0.9 --ema-warmup --out "$W/probe.json" &&
  grep -q sr_fresh_states "$W/probe.json" && grep -q open_loop_mismatched_image "$W/probe.json" && grep -q demo_chunk_replay_success "$W/probe.json"
}

# a wrist-camera backbone; a stream with the weight average, its warm-up and the cosine decay; --final-eval reproduces its last row
wrist_ema_cosine_stream() {
  "$BIN/lvla_pretrain" --wrist-camera --demos 1 --steps 2 --batch 2 --eval-episodes 0 --out "$W/wrist.safetensors" &&
  "$BIN/lvla_lifelong" --preset tiny --tasks 1 --steps 30 --methods er --ema 0.9 --ema-warmup --lr-decay cosine --temperature 0 --backbone "$W/wrist.safetensors" --out "$W/wrist_run" &&
  "$BIN/lvla_lifelong" --preset tiny --tasks 1 --steps 30 --methods er --ema 0.9 --ema-warmup --lr-decay cosine --temperature 0 --backbone "$W/wrist.safetensors" --out "$W/wrist_run" --final-eval | grep -q 'reproduces its last evaluation' &&
  grep -q '"lr_decay_steps": 30' "$W/wrist_run/runs/er_seed0/run.json"
}

# --resume refuses another --lr-decay
resume_refuses_other_decay() {
  { ! "$BIN/lvla_lifelong" --preset tiny --tasks 1 --steps 30 --methods er --ema 0.9 --ema-warmup --temperature 0 --backbone "$W/wrist.safetensors" --out "$W/wrist_run" --resume > "$W/decay.log" 2>&1; } &&
  grep -q 'was run with --lr-decay cosine (this call: none)' "$W/decay.log"
}

# --resume refuses another --ema
resume_refuses_other_ema() {
  { ! "$BIN/lvla_lifelong" --preset tiny --tasks 1 --steps 30 --methods er --lr-decay cosine --temperature 0 --backbone "$W/wrist.safetensors" --out "$W/wrist_run" --resume > "$W/ema.log" 2>&1; } &&
  grep -q 'was run with --ema 0.9 (this call: 0)' "$W/ema.log"
}

# --final-eval of finished runs writes its table and is deterministic
final_eval_deterministic() {
  "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods er,sft --backbone "$W/backbone.safetensors" --out "$W/run" --final-eval --temperature 0.5 --replan 8 --eval-episodes 2 &&
  test -f "$W/run/final_eval_temperature0.5_replan8_episodes2.md" &&
  grep -v eval_seconds "$W/run/runs/er_seed0/final_eval/temperature0.5_replan8_episodes2.json" > "$W/final_eval_first.json" &&
  "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods er --backbone "$W/backbone.safetensors" --out "$W/run" --final-eval --temperature 0.5 --replan 8 --eval-episodes 2 &&
  grep -v eval_seconds "$W/run/runs/er_seed0/final_eval/temperature0.5_replan8_episodes2.json" > "$W/final_eval_second.json" &&
  cmp "$W/final_eval_first.json" "$W/final_eval_second.json" &&
  grep -q '"replan": 8' "$W/final_eval_first.json" &&
  # the stream's own settings (temperature 1: per-episode samplers) reproduce its last row
  "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods er --backbone "$W/backbone.safetensors" --out "$W/run" --final-eval |
    grep -q 'reproduces its last evaluation'
}

# --resume refuses another --temperature; --final-eval refuses a missing folder and a replan beyond the chunk
final_eval_refusals() {
  { ! "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods er --temperature 0.5 --backbone "$W/backbone.safetensors" --out "$W/run" --resume > "$W/temp.log" 2>&1; } &&
  grep -q 'or --final-eval to evaluate' "$W/temp.log" &&
  { ! "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods er --backbone "$W/backbone.safetensors" --out "$W/none" --final-eval > "$W/none.log" 2>&1; } &&
  grep -q 'results directory .*none. not found' "$W/none.log" &&
  { ! "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods er --replan 9 --backbone "$W/backbone.safetensors" --out "$W/run" --final-eval > "$W/replan.log" 2>&1; } &&
  grep -q 'chunks of 8 actions' "$W/replan.log"
}

# lvla_rollouts with temporal ensembling (the decay of either sign) traces how episodes end
rollouts_ensemble() {
  "$BIN/lvla_rollouts" --policy "$W/run/runs/er_seed0/final_policy.safetensors" --tasks open_drawer,press_button --episodes 1 --ensemble 0.1 --verbose --out "$W/rollouts.json" &&
  grep -q grasped_not_lifted "$W/rollouts.json" && grep -q '"ensemble": 0.1' "$W/rollouts.json" &&
  "$BIN/lvla_rollouts" --policy "$W/run/runs/er_seed0/final_policy.safetensors" --tasks open_drawer --episodes 1 --ensemble -0.1 --out "$W/rollouts_oldest.json" &&
  grep -q '"ensemble": -0.1' "$W/rollouts_oldest.json"
}

# lvla_rollouts records --first-seed and --inference-steps
rollouts_settings() {
  "$BIN/lvla_rollouts" --policy "$W/wrist.safetensors" --tasks pick_up_red_cube --first-seed 3 --episodes 1 --replan 8 --inference-steps 3 --out "$W/rollouts_wrist.json" &&
  grep -q '"seed": 3' "$W/rollouts_wrist.json" && grep -q '"inference_steps": 3' "$W/rollouts_wrist.json"
}

# lvla_rollouts --gate-alpha: an oracle gate on a LifelongVLA policy is recorded; a gate setting on a
# policy without a gate, and --newest without the oracle, are refused
rollouts_gate_alpha() {
  "$BIN/lvla_rollouts" --policy "$W/run/runs/lifelong_vla_seed0/final_policy.safetensors" --tasks open_drawer,press_button --episodes 1 --gate-alpha oracle --out "$W/rollouts_oracle.json" &&
  grep -q '"gate_alpha": "oracle"' "$W/rollouts_oracle.json" && grep -q '"newest": "press_button"' "$W/rollouts_oracle.json" &&
  { ! "$BIN/lvla_rollouts" --policy "$W/run/runs/er_seed0/final_policy.safetensors" --tasks open_drawer --gate-alpha 1 --out "$W/r.json" > "$W/gate_er.log" 2>&1; } &&
  grep -q "sets a dual-LoRA gate" "$W/gate_er.log" &&
  { ! "$BIN/lvla_rollouts" --policy "$W/run/runs/lifelong_vla_seed0/final_policy.safetensors" --tasks open_drawer --newest open_drawer --out "$W/r.json" > "$W/gate_newest.log" 2>&1; } &&
  grep -q "pass --gate-alpha oracle" "$W/gate_newest.log"
}

# lvla_gate_probe: a dual-LoRA policy adds the learned gate's probe, a backbone has none; one task
# is refused
gate_probe() {
  "$BIN/lvla_gate_probe" --policy "$W/run/runs/lifelong_vla_seed0/final_policy.safetensors" --tasks open_drawer,press_button --states 10 --max-expert-steps 3 --out "$W/gate_probe.json" > "$W/gate_probe.log" &&
  grep -q '"features": "gate_alpha"' "$W/gate_probe.json" && grep -q '^| context_one_instruction | ' "$W/gate_probe.log" &&
  grep -q '"gate_alpha_task_means"' "$W/gate_probe.json" && grep -q '"decoder.blocks.0.attn.q"' "$W/gate_probe.json" &&
  { ! command -v gnuplot > /dev/null || { python3 "$SRC/tools/plot_gate_alpha.py" --report "t=$W/gate_probe.json" --out "$W/gate_alpha.png" > /dev/null &&
    [ -s "$W/gate_alpha.png" ] && [ "$(wc -l < "$W/gate_alpha_0.dat")" = 3 ]; }; } &&
  "$BIN/lvla_gate_probe" --policy "$W/backbone.safetensors" --tasks open_drawer,press_button --states 10 --out "$W/gate_probe_bb.json" > /dev/null &&
  ! grep -q '"gate_alpha"' "$W/gate_probe_bb.json" &&
  { ! "$BIN/lvla_gate_probe" --policy "$W/backbone.safetensors" --tasks open_drawer --out "$W/g.json" > "$W/gate_probe_one.log" 2>&1; } &&
  grep -q "needs at least 2 tasks" "$W/gate_probe_one.log"
}

# lvla_rollouts refuses a backbone without --first-seed
rollouts_need_first_seed() {
  { ! "$BIN/lvla_rollouts" --policy "$W/backbone.safetensors" --tasks pick_up_red_cube --out "$W/r.json" > "$W/rollouts_seed.log" 2>&1; } &&
  grep -q 'pass --first-seed' "$W/rollouts_seed.log"
}

# joint_offline trains one stage and reports the final row only
joint_offline() {
  "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods joint_offline,joint --backbone "$W/backbone.safetensors" --out "$W/offline" > "$W/offline.log" &&
  grep -q 'joint_offline seed 0. all 2 tasks .*step   20/20' "$W/offline.log" &&
  grep -q '"steps_per_stage": 20' "$W/offline/runs/joint_offline_seed0/run.json" &&
  grep -q '"FOR": null' "$W/offline/runs/joint_offline_seed0/run.json" &&
  grep -q '^| joint_offline | - | - |' "$W/offline/tables.md"
}

# joint_offline resumes without collecting again and refuses other steps
joint_offline_resume() {
  "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods joint_offline --backbone "$W/backbone.safetensors" --out "$W/offline" --resume > "$W/offline_resume.log" &&
  grep -q 'resuming after task 2' "$W/offline_resume.log" && ! grep -q 'collected' "$W/offline_resume.log" &&
  { ! "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods joint_offline --offline-steps 7 --backbone "$W/backbone.safetensors" --out "$W/offline" --resume > "$W/offline_steps.log" 2>&1; } &&
  grep -q 'was run with steps per stage 20 (this call: 7)' "$W/offline_steps.log"
}

# --train-decoder is recorded, checked on --resume and refused where no variant exists
train_decoder() {
  "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods joint_offline --train-decoder --backbone "$W/backbone.safetensors" --out "$W/offline_dec" > "$W/offline_dec.log" &&
  grep -q '"train_decoder": true' "$W/offline_dec/runs/joint_offline_seed0/run.json" &&
  { ! "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods joint_offline --backbone "$W/backbone.safetensors" --out "$W/offline_dec" --resume > "$W/offline_dec_resume.log" 2>&1; } &&
  grep -q 'was run with --train-decoder true (this call: false)' "$W/offline_dec_resume.log" &&
  { ! "$BIN/lvla_lifelong" --preset tiny --methods er --train-decoder --backbone "$W/backbone.safetensors" --out "$W/er_dec" > "$W/er_dec.log" 2>&1; } &&
  grep -q 'er has no such variant' "$W/er_dec.log"
}

# --object-loss is recorded, its head saved in the learner state, and checked on --resume
object_loss() {
  "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods joint_offline,er --object-loss 0.5 --backbone "$W/backbone.safetensors" --out "$W/objects" > "$W/objects.log" &&
  grep -q 'objects [0-9][.][0-9]' "$W/objects.log" && grep -q '"object_loss": 0.5' "$W/objects/runs/joint_offline_seed0/run.json" &&
  test -f "$W/objects/runs/er_seed0/state/task-0002/aux_head.safetensors" &&
  { ! "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods er --backbone "$W/backbone.safetensors" --out "$W/objects" --resume > "$W/objects_resume.log" 2>&1; } &&
  grep -q 'was run with --object-loss 0.5 (this call: 0)' "$W/objects_resume.log"
}

# --lr-lora is recorded, checked on --resume and refused where no method uses it
lr_lora() {
  "$BIN/lvla_lifelong" --preset tiny --tasks 2 --steps 30 --methods er --lr-decay cosine --lr-lora 2e-3 --backbone "$W/backbone.safetensors" --out "$W/lr_lora" &&
  grep -q '"lr_lora": 0.002' "$W/lr_lora/runs/er_seed0/run.json" &&
  { ! "$BIN/lvla_lifelong" --preset tiny --tasks 2 --steps 30 --methods er --lr-decay cosine --backbone "$W/backbone.safetensors" --out "$W/lr_lora" --resume > "$W/lr_lora_resume.log" 2>&1; } &&
  grep -q 'was run with --lr-lora 0.002 (this call: 0.001)' "$W/lr_lora_resume.log" &&
  { ! "$BIN/lvla_lifelong" --preset tiny --methods lifelong_vla --lr-lora 2e-3 --backbone "$W/backbone.safetensors" --out "$W/lr_lora_dual" > "$W/lr_lora_dual.log" 2>&1; } &&
  grep -q 'trains none: the dual pathways' "$W/lr_lora_dual.log"
}

# the tied-gate ablation runs its stream with the oracle gate; --distill-reduction is recorded,
# concerns distilling methods only (ER resumes as finished) and refuses another on --resume
tied_gate_distill_sum() {
  "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods lifelong_vla_tied_gate,er --distill-reduction sum --backbone "$W/backbone.safetensors" --out "$W/tied" > "$W/tied.log" &&
  grep -q '"distill_reduction": "sum"' "$W/tied/runs/lifelong_vla_tied_gate_seed0/run.json" &&
  grep -q '^| lifelong_vla_tied_gate |' "$W/tied/tables.md" &&
  "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods er --backbone "$W/backbone.safetensors" --out "$W/tied" --resume > "$W/tied_er.log" &&
  grep -q 'resuming after task 2' "$W/tied_er.log" &&
  { ! "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods lifelong_vla_tied_gate --backbone "$W/backbone.safetensors" --out "$W/tied" --resume > "$W/tied_resume.log" 2>&1; } &&
  grep -q 'was run with --distill-reduction sum (this call: mean)' "$W/tied_resume.log"
}

# --augment trains on augmented images (raw replay re-augments) and is recorded
augment_stream() {
  "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods lifelong_vla_raw_replay --augment --backbone "$W/backbone.safetensors" --out "$W/augment" > "$W/augment.log" &&
  grep -q '"augment": true' "$W/augment/runs/lifelong_vla_raw_replay_seed0/run.json" &&
  grep -q '"augment": false' "$W/run/runs/er_seed0/run.json"
}

# lvla_pool_runs pools folders into paired intervals, names the units it leaves out, and refuses
# runs of one method made with other settings and unknown methods; --arm pairs arms by seed
pool_runs() {
  "$BIN/lvla_pool_runs" --runs "$W/run,$W/tied" --methods er,lifelong_vla --out "$W/pool.json" > "$W/pool.log" &&
  grep -q '^| er - lifelong_vla | ' "$W/pool.log" && grep -q 'Left out .*tied seed 0 (no lifelong_vla);' "$W/pool.log" &&
  grep -q '"verdict"' "$W/pool.json" &&
  { ! "$BIN/lvla_pool_runs" --runs "$W/run,$W/lr_lora" --methods er > "$W/pool_bad.log" 2>&1; } &&
  grep -q 'must agree in every setting but the task order' "$W/pool_bad.log" &&
  { ! "$BIN/lvla_pool_runs" --runs "$W/run" --methods nope > "$W/pool_unknown.log" 2>&1; } &&
  grep -q "unknown method 'nope'" "$W/pool_unknown.log" &&
  "$BIN/lvla_pool_runs" --arm plain=$W/run:lifelong_vla --arm tied=$W/tied:lifelong_vla_tied_gate --out "$W/arms.json" > "$W/arms.log" &&
  grep -q '^| plain - tied | ' "$W/arms.log" && grep -q '"tied": ".*tied:lifelong_vla_tied_gate"' "$W/arms.json" &&
  { ! "$BIN/lvla_pool_runs" --arm plain --out "$W/a.json" > "$W/arms_bad.log" 2>&1; } && grep -q 'expected LABEL=FOLDER:METHOD' "$W/arms_bad.log" &&
  { ! "$BIN/lvla_pool_runs" --arm a=$W/run:er --runs "$W/run" > "$W/arms_both.log" 2>&1; } && grep -q 'excludes' "$W/arms_both.log" &&
  # a '+' group of folders holds one sweep between them (here each method from another folder); a
  # seed may come from one of them only, and methods run with other settings are not paired
  "$BIN/lvla_pool_runs" --runs "$W/run+$W/tied" --methods lifelong_vla,lifelong_vla_tied_gate > "$W/group.log" &&
  grep -q '^| lifelong_vla - lifelong_vla_tied_gate | ' "$W/group.log" && grep -q '^lvla_pool_runs: 1 folder(s), 1 (folder, seed) unit(s)' "$W/group.log" &&
  "$BIN/lvla_pool_runs" --arm tied="$W/run+$W/tied:lifelong_vla_tied_gate" --arm plain=$W/run:lifelong_vla > "$W/group_arms.log" &&
  grep -q '^| tied - plain | ' "$W/group_arms.log" &&
  { ! "$BIN/lvla_pool_runs" --runs "$W/run+$W/tied" --methods er > "$W/group_twice.log" 2>&1; } &&
  grep -q 'has er seed 0 twice' "$W/group_twice.log" &&
  { ! "$BIN/lvla_pool_runs" --runs "$W/run+$W/augment" --methods er,lifelong_vla_raw_replay > "$W/group_other.log" 2>&1; } &&
  grep -q 'was run with --augment true, .* must come from one sweep' "$W/group_other.log" &&
  # an unfinished run (a sweep still running) leaves its unit out, named with its reason
  rm -rf "$W/unfinished" && cp -r "$W/run" "$W/unfinished" &&
  python3 - "$W/unfinished/runs/er_seed0/run.json" <<'PY' &&
import json, sys
j = json.load(open(sys.argv[1]))
j["completed_tasks"] = 1  # as a run stands after its first task: no last evaluation yet
for k in ("final_episode_success", "metrics"):
    j.pop(k, None)
json.dump(j, open(sys.argv[1], "w"))
PY
  "$BIN/lvla_pool_runs" --runs "$W/run,$W/unfinished" --methods er,lifelong_vla --out "$W/pool_unfinished.json" > "$W/pool_unfinished.log" &&
  grep -q '^lvla_pool_runs: 2 folder(s), 1 (folder, seed) unit(s) with every method (1 left out, 1 unfinished' "$W/pool_unfinished.log" &&
  grep -q "Left out .*unfinished seed 0 (er unfinished (1 of [0-9]* tasks));" "$W/pool_unfinished.log" &&
  python3 - "$W/pool_unfinished.json" <<'PY' &&
import json, sys
j = json.load(open(sys.argv[1]))
u = j["unfinished"]
assert len(u) == 1 and u[0]["method"] == "er" and u[0]["seed"] == 0 and u[0]["completed_tasks"] == 1, u
assert len(j["left_out"]) == 1 and len(j["units"]) == 1, j
PY
  # with --arm: an arm's unfinished seed is left out, named by the arm's folder and method (arm a
  # has a finished seed 0 and an unfinished seed 1, arm b seed 0 alone)
  rm -rf "$W/arm2" && mkdir -p "$W/arm2/runs" && cp -r "$W/run/runs/er_seed0" "$W/arm2/runs/" &&
  cp -r "$W/unfinished/runs/er_seed0" "$W/arm2/runs/er_seed1" &&
  python3 -c 'import json, sys; f = sys.argv[1]; j = json.load(open(f)); j["seed"] = 1; json.dump(j, open(f, "w"))' "$W/arm2/runs/er_seed1/run.json" &&
  "$BIN/lvla_pool_runs" --arm a="$W/arm2:er" --arm b="$W/run:lifelong_vla" --out "$W/pool_arms_unfinished.json" > "$W/pool_arms_unfinished.log" &&
  grep -q '^lvla_pool_runs: 2 arm(s), 1 seed(s) with a run of every arm (1 left out, 1 unfinished' "$W/pool_arms_unfinished.log" &&
  grep -q 'Left out (not every arm has a finished run there): seed 1 (a unfinished (1 of [0-9]* tasks), no b);' "$W/pool_arms_unfinished.log" &&
  python3 - "$W/pool_arms_unfinished.json" "$W/arm2" <<'PY' &&
import json, sys
u = json.load(open(sys.argv[1]))["unfinished"]
assert len(u) == 1 and u[0]["arm"] == "a" and u[0]["method"] == "er" and u[0]["folder"] == sys.argv[2] and u[0]["seed"] == 1, u
PY
  { ! "$BIN/lvla_pool_runs" --arm a="$W/unfinished:er" --arm b="$W/run:er" > "$W/pool_unfinished_arms.log" 2>&1; } &&
  grep -q "no finished run of 'er' in .*unfinished (its runs there are unfinished" "$W/pool_unfinished_arms.log" &&
  { ! "$BIN/lvla_pool_runs" --runs "$W/run+$W/unfinished" --methods er > "$W/pool_group_unfinished.log" 2>&1; } &&
  grep -q "er seed 0 twice (.*, unfinished).*remove the copy not to pool" "$W/pool_group_unfinished.log" &&
  { ! "$BIN/lvla_pool_runs" --runs "$W/unfinished" --methods er > "$W/pool_none.log" 2>&1; } &&
  grep -q "no finished run of 'er' .*its runs there are unfinished" "$W/pool_none.log"
}

# a backbone with another patch size and the contact drawer expert records both
patch16_backbone() {
  "$BIN/lvla_pretrain" --image-size 32 --patch 16 --demos 1 --steps 2 --batch 2 --eval-episodes 1 --drawer-approach contact --out "$W/patch16.safetensors" &&
  grep -q '"patch": 16' "$W/patch16.safetensors.json" && grep -q '"drawer_approach": "contact"' "$W/patch16.safetensors.json"
}

# a stream on that backbone runs with its image size and records its drawer approach
patch16_stream() {
  "$BIN/lvla_lifelong" --preset tiny --tasks 1 --methods er --drawer-approach contact --backbone "$W/patch16.safetensors" --out "$W/patch16_run" > "$W/patch16_run.log" &&
  grep -q 'contact drawer approach' "$W/patch16_run.log" &&
  grep -q '"drawer_approach": "contact"' "$W/patch16_run/runs/er_seed0/run.json"
}

# the harness check: a backbone's demonstrations, replayed as their own chunks, succeed
demo_chunk_replay() {
  "$BIN/lvla_probe" --backbone "$W/patch16.safetensors" --task stack_green_on_red --demos 2 --heldout 2 --steps 2 --batch 2 --episodes 1 --checkpoints 1 --out "$W/probe_patch16.json" &&
  grep -q '"demo_chunk_replay_success": 1.0' "$W/probe_patch16.json"
}

# lvla_position_probe on one and two cameras; on the multi-scene suite only the objects of each
# task's scene are probed (the hallway has the blue cube and the plate); a missing policy refused
position_probe() {
  "$BIN/lvla_position_probe" --backbone "$W/patch16.safetensors" --tasks pick_up_red_cube,open_drawer --states 10 --expert-steps 2 --out "$W/position_probe.json" &&
  grep -q '"mean_cubes_rmse_xy_cm"' "$W/position_probe.json" && grep -q '"random_h_pre_tokens"' "$W/position_probe.json" &&
  "$BIN/lvla_position_probe" --backbone "$W/wrist.safetensors" --tasks pick_up_red_cube --states 10 --out "$W/position_probe_wrist.json" &&
  "$BIN/lvla_position_probe" --policy "$W/patch16.safetensors" --scenes multi --tasks pick_up_blue_cube,open_drawer --states 10 --out "$W/position_probe_multi.json" &&
  python3 -c "import json,sys; j=json.load(open(sys.argv[1])); t=j['tasks'][0]['h_pre_tokens']['rmse_cm']; m=j['mean_rmse_cm']['pixels']
sys.exit(not (j['scenes']=='multi' and j['tasks_per_object']==[1,1,2,1,0] and t[0] is None and t[1] is None and t[4] is None
  and t[2] > 0 and t[3] > 0 and m[4] is None and m[2] > 0))" "$W/position_probe_multi.json" &&
  { ! "$BIN/lvla_position_probe" --backbone "$W/missing.safetensors" --out "$W/p.json" > "$W/probe_missing.log" 2>&1; } &&
  grep -q 'run lvla_pretrain first' "$W/probe_missing.log" &&
  grep -q '"cameras": 2' "$W/wrist.safetensors.json"
}

# the last evaluation's --final-episodes: every episode's outcome in run.json, the tables' Wilson
# and paired bootstrap intervals; fewer than --eval-episodes is refused, a damaged outcome string
# makes --resume use the snapshot's record;
# a dual-LoRA run records AdamW's convention and one made with the old one is refused
final_episodes_intervals() {
  "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods er,lifelong_vla --seeds 0 1 --final-episodes 3 --backbone "$W/backbone.safetensors" --out "$W/final3" > "$W/final3.log" &&
  grep -q '1 eval episodes/task, 3 at the last evaluation' "$W/final3.log" &&
  test "$(grep -A3 '"final_episode_success"' "$W/final3/runs/er_seed1/run.json" | grep -c '"[01][01][01]"')" = 2 &&
  grep -q '"final_episodes": 3' "$W/final3/runs/er_seed1/run.json" &&
  grep -q 'Wilson 95 % intervals' "$W/final3/tables.md" && grep -q '| er | 6 |' "$W/final3/tables.md" &&
  grep -q '| er - lifelong_vla | 2 |' "$W/final3/tables.md" &&
  grep -q '"adamw_zero_gradient_steps": "skipped"' "$W/final3/runs/lifelong_vla_seed0/run.json" &&
  { ! "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods er --eval-episodes 4 --final-episodes 3 --out "$W/final_few" > "$W/final_few.log" 2>&1; } &&
  grep -q -- '--final-episodes (3) must be at least --eval-episodes (4)' "$W/final_few.log" &&
  cp -r "$W/final3" "$W/final3_bad" &&
  python3 - "$W/final3_bad/runs/er_seed0/run.json" "$W/final3_bad/runs/lifelong_vla_seed0/run.json" <<'PY' &&
import json, sys
j = json.load(open(sys.argv[1])); j["final_episode_success"][0] = "01"; json.dump(j, open(sys.argv[1], "w"))
j = json.load(open(sys.argv[2])); j["adamw_zero_gradient_steps"] = "counted"; json.dump(j, open(sys.argv[2], "w"))
PY
  "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods er --seeds 0 --final-episodes 3 --backbone "$W/backbone.safetensors" --out "$W/final3_bad" --resume > "$W/final3_bad.log" 2>&1 &&
  grep -q "final_episode_success\[0\] must be 3 characters 0 or 1, got '01'; using the snapshot's copy" "$W/final3_bad.log" &&
  { ! "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods lifelong_vla --seeds 0 --final-episodes 3 --backbone "$W/backbone.safetensors" --out "$W/final3_bad" --resume > "$W/final3_old.log" 2>&1; } &&
  grep -q 'AdamW on steps without a gradient counted (this call: skipped)' "$W/final3_old.log"
}

# the multi-scene suite: a backbone pretrained in it records it; a stream in it records it, notes a
# backbone of other scenes, and --resume refuses the single scene
multi_scene_stream() {
  "$BIN/lvla_pretrain" --scenes multi --demos 1 --steps 2 --batch 2 --eval-episodes 0 --out "$W/multi.safetensors" &&
  python3 -c "import json,struct,sys; f=open(sys.argv[1],'rb'); n=struct.unpack('<Q',f.read(8))[0]; m=json.loads(f.read(n))['__metadata__']; sys.exit(m['lvla.pretrain.scenes']!='multi')" "$W/multi.safetensors" &&
  "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods er --scenes multi --backbone "$W/multi.safetensors" --out "$W/multi_run" > "$W/multi_run.log" &&
  grep -q '"scenes": "multi"' "$W/multi_run/runs/er_seed0/run.json" && ! grep -q 'was pretrained with --scenes' "$W/multi_run.log" &&
  "$BIN/lvla_lifelong" --preset tiny --tasks 1 --methods sft --scenes multi --backbone "$W/backbone.safetensors" --out "$W/multi_run_single_backbone" > "$W/multi_single.log" &&
  grep -q 'was pretrained with --scenes single, this stream runs --scenes multi' "$W/multi_single.log" &&
  { ! "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods er --backbone "$W/multi.safetensors" --out "$W/multi_run" --resume > "$W/multi_resume.log" 2>&1; } &&
  grep -q 'was run with --scenes multi (this call: single)' "$W/multi_resume.log"
}

checks=(pretrain_backbone stream_tables jobs2_identical threads_eval_batch_identical tables_cover_earlier_seeds tables_leave_out_other_settings resume_refuses_other_demos resume_finished_run resume_refuses_other_layout resume_refuses_retired_setting resume_refuses_other_drawer gate_record probe wrist_ema_cosine_stream resume_refuses_other_decay resume_refuses_other_ema final_eval_deterministic final_eval_refusals rollouts_ensemble rollouts_settings rollouts_gate_alpha gate_probe rollouts_need_first_seed joint_offline joint_offline_resume train_decoder object_loss lr_lora tied_gate_distill_sum augment_stream pool_runs patch16_backbone patch16_stream demo_chunk_replay position_probe final_episodes_intervals multi_scene_stream)
[ $# -gt 0 ] && checks=("$@")
source "$(dirname "$0")/check_runner.sh"
run_checks "$W" "${checks[@]}"
