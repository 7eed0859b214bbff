"""The memory recipe: how the scene state is carried in training and where it may act, beyond the paper's cold prior.

- `scene_prior_store`: `train_prior_mode="stored"`, the scene each sample handed on in the previous pass;
- `truncated_bptt`: `train_prior_mode="bptt"`, W consecutive calls unrolled with the gradient through each write-back;
- `prior_carry`: `memory.prior_carry="gated"`, a learned update gate between the old prior and the written-back scene;
- `scene_to_state`: `memory.scene_to_state` / `memory.scene_to_keypoints`, zero-initialised routes from s_p into the expert's state;
- `cue_recall`, `cue_recall_targets`: `memory.cue_recall_weight`, a privileged loss that trains the keypoint route to write
  back what a recording with the cue kept in view shows.

The policy calls these at the points where they act (modeling_evoscene.py, model/evoscene_model.py); the numbers
behind each are in docs/RESULTS.md (memory) and docs/notebook/memory.md.
"""
