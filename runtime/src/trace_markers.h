#pragma once

// Empty functions the session calls as each stage of a frame starts; "other" as one ends (the
// frame's work outside the stages: the grey frame, the self-check), "none" as the frame ends.
// They do nothing. A profiler that sees only the instruction stream (bench/arm/tb_profile.c,
// a QEMU plugin) splits its counts by stage when one of them runs, so the shipped binary can be
// profiled as it is. Each is a distinct function that is never inlined or merged (noipa).
extern "C" {
void dvo_trace_stage_none(void);
void dvo_trace_stage_other(void);
void dvo_trace_stage_preprocess(void);
void dvo_trace_stage_encoder(void);
void dvo_trace_stage_decoder(void);
void dvo_trace_stage_depth_head(void);
void dvo_trace_stage_pose_head(void);
void dvo_trace_stage_pose_refine(void);
}
