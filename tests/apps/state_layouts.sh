#!/usr/bin/env bash
# Backbones with the gripper-only robot state, end to end, and the object loss's TCP targets.
# Usage: state_layouts.sh BIN_DIR WORK_DIR [CHECK...]  (no CHECK: all, in order; later checks use earlier outputs).
# Each check is one function; a failure names it. Run from CTest (tests/apps/CMakeLists.txt).
set -u
BIN=$1; W=$2; shift 2

# a gripper-only backbone records its state; a stream on it records it and its policy rolls out
gripper_state() {
  "$BIN/lvla_pretrain" --state gripper --demos 1 --steps 2 --batch 2 --eval-episodes 1 --out "$W/gripper.safetensors" &&
  grep -q '"state": "gripper"' "$W/gripper.safetensors.json" &&
  "$BIN/lvla_lifelong" --preset tiny --tasks 1 --methods joint_offline --backbone "$W/gripper.safetensors" --out "$W/gripper_run" > "$W/gripper_run.log" &&
  grep -q '^lvla_lifelong: .* gripper state' "$W/gripper_run.log" && grep -q '"state": "gripper"' "$W/gripper_run/runs/joint_offline_seed0/run.json" &&
  "$BIN/lvla_rollouts" --policy "$W/gripper_run/runs/joint_offline_seed0/final_policy.safetensors" --tasks pick_up_red_cube --first-seed 3 --episodes 1 --out "$W/rollouts.json" &&
  grep -q '"seed": 3' "$W/rollouts.json"
}

# --resume refuses a backbone with another robot state
resume_refuses_other_state() {
  "$BIN/lvla_pretrain" --demos 1 --steps 2 --batch 2 --eval-episodes 0 --out "$W/pose.safetensors" &&
  grep -q '"state": "pose"' "$W/pose.safetensors.json" &&
  { ! "$BIN/lvla_lifelong" --preset tiny --tasks 1 --methods joint_offline --backbone "$W/pose.safetensors" --out "$W/gripper_run" --resume > "$W/resume.log" 2>&1; } &&
  grep -q 'robot state gripper (this call: pose)' "$W/resume.log"
}

# --object-loss-targets objects_tcp: a 13-row head, recorded, checked on --resume
object_loss_targets_objects_tcp() {
  "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods er --object-loss 0.5 --object-loss-targets objects_tcp --backbone "$W/gripper.safetensors" --out "$W/tcp_run" > "$W/tcp_run.log" &&
  grep -q '"object_loss_targets": "objects_tcp"' "$W/tcp_run/runs/er_seed0/run.json" &&
  grep -a -q '"shape":\[13,' "$W/tcp_run/runs/er_seed0/state/task-0002/aux_head.safetensors" &&
  { ! "$BIN/lvla_lifelong" --preset tiny --tasks 2 --methods er --object-loss 0.5 --backbone "$W/gripper.safetensors" --out "$W/tcp_run" --resume > "$W/tcp_resume.log" 2>&1; } &&
  grep -q 'was run with --object-loss-targets objects_tcp (this call: objects)' "$W/tcp_resume.log"
}

# --object-loss-targets tcp: a 3-row head; the targets refused without the loss
object_loss_targets_tcp() {
  "$BIN/lvla_lifelong" --preset tiny --tasks 1 --methods er --object-loss 0.5 --object-loss-targets tcp --backbone "$W/gripper.safetensors" --out "$W/tcp_only" > "$W/tcp_only.log" &&
  grep -q ' tcp [0-9][.][0-9]' "$W/tcp_only.log" && grep -q ' objects_tcp [0-9][.][0-9]' "$W/tcp_run.log" &&
  grep -a -q '"shape":\[3,' "$W/tcp_only/runs/er_seed0/state/task-0001/aux_head.safetensors" &&
  { ! "$BIN/lvla_lifelong" --preset tiny --tasks 1 --methods er --object-loss-targets tcp --backbone "$W/gripper.safetensors" --out "$W/tcp_noweight" > "$W/tcp_noweight.log" 2>&1; } &&
  grep -q 'object-loss-targets sets what the object loss regresses: pass --object-loss W' "$W/tcp_noweight.log"
}

checks=(gripper_state resume_refuses_other_state object_loss_targets_objects_tcp object_loss_targets_tcp)
[ $# -gt 0 ] && checks=("$@")
source "$(dirname "$0")/check_runner.sh"
run_checks "$W" "${checks[@]}"
