#include "trace_markers.h"

// The asm statement gives every body a side effect the compiler must keep.
#define DVO_TRACE_MARKER(name) \
  extern "C" __attribute__((noipa)) void name(void) { __asm__ volatile(""); }

DVO_TRACE_MARKER(dvo_trace_stage_none)
DVO_TRACE_MARKER(dvo_trace_stage_other)
DVO_TRACE_MARKER(dvo_trace_stage_preprocess)
DVO_TRACE_MARKER(dvo_trace_stage_encoder)
DVO_TRACE_MARKER(dvo_trace_stage_decoder)
DVO_TRACE_MARKER(dvo_trace_stage_depth_head)
DVO_TRACE_MARKER(dvo_trace_stage_pose_head)
DVO_TRACE_MARKER(dvo_trace_stage_pose_refine)
