/* tb_profile: a QEMU TCG plugin that counts how often every translated block runs, per stage.
 *
 *   qemu-aarch64 -plugin build/predict/tb_profile.so,out=FILE[,marker=PREFIX] PROGRAM ...
 *
 * A stage is entered when a block of a function whose name starts with PREFIX runs (default
 * "dvo_trace_stage_": the runtime calls dvo_trace_stage_encoder() and the like as a stage starts,
 * dvo_trace_stage_other() as it ends, dvo_trace_stage_none() as the frame ends). Blocks that run
 * before any marker count in stage "none". At exit FILE gets, per block that ran: its address, instruction count, bytes (hex), the
 * function it is in, and its run count per stage on each thread (QEMU's vCPU index); and per
 * stage, how often it was entered. That is the dynamic instruction count per stage and thread,
 * and the code to hand llvm-mca (bench/arm/predict.py).
 *
 * Each thread counts into its own slots (threads past kMaxThreads share the last); the current
 * stage is the one the marking thread last entered, which is right for workers that run a
 * stage's parallel loops and then wait (the runtime's pool polls briefly, then sleeps). The
 * declarations below are QEMU's documented plugin API (version 1, QEMU 7.2), written out because
 * Debian ships no header.
 */
#include <inttypes.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef uint64_t qemu_plugin_id_t;
struct qemu_plugin_tb;
struct qemu_plugin_insn;
typedef struct qemu_info_t qemu_info_t;
enum qemu_plugin_cb_flags { QEMU_PLUGIN_CB_NO_REGS };
typedef void (*qemu_plugin_vcpu_tb_trans_cb_t)(qemu_plugin_id_t id, struct qemu_plugin_tb* tb);
typedef void (*qemu_plugin_vcpu_udata_cb_t)(unsigned int vcpu_index, void* userdata);
typedef void (*qemu_plugin_udata_cb_t)(qemu_plugin_id_t id, void* userdata);

void qemu_plugin_register_vcpu_tb_trans_cb(qemu_plugin_id_t id, qemu_plugin_vcpu_tb_trans_cb_t cb);
void qemu_plugin_register_vcpu_tb_exec_cb(struct qemu_plugin_tb* tb, qemu_plugin_vcpu_udata_cb_t cb,
                                          enum qemu_plugin_cb_flags flags, void* userdata);
void qemu_plugin_register_atexit_cb(qemu_plugin_id_t id, qemu_plugin_udata_cb_t cb, void* userdata);
size_t qemu_plugin_tb_n_insns(const struct qemu_plugin_tb* tb);
uint64_t qemu_plugin_tb_vaddr(const struct qemu_plugin_tb* tb);
struct qemu_plugin_insn* qemu_plugin_tb_get_insn(const struct qemu_plugin_tb* tb, size_t idx);
const void* qemu_plugin_insn_data(const struct qemu_plugin_insn* insn);
size_t qemu_plugin_insn_size(const struct qemu_plugin_insn* insn);
const char* qemu_plugin_insn_symbol(const struct qemu_plugin_insn* insn);

__attribute__((visibility("default"))) int qemu_plugin_version = 1;

enum { kMaxStages = 16, kMaxThreads = 8, kMaxBlockBytes = 4096 };

typedef struct Block {
  uint64_t vaddr;
  uint32_t n_insns, n_bytes;
  int marker; /* the stage this block enters, or -1 */
  const char* symbol;
  uint64_t runs[kMaxThreads][kMaxStages];
  unsigned char* bytes;
  struct Block* next;
} Block;

static Block* blocks;
static char* stage_names[kMaxStages] = {"none"};
static int n_stages = 1;
static uint64_t stage_entries[kMaxStages];
static int current_stage;
static char marker_prefix[128] = "dvo_trace_stage_";
static char out_path[1024];

static int stage_index(const char* name) {
  for (int i = 0; i < n_stages; ++i)
    if (strcmp(stage_names[i], name) == 0) return i;
  if (n_stages == kMaxStages) {
    fprintf(stderr, "tb_profile: more than %d stages\n", kMaxStages);
    exit(2);
  }
  stage_names[n_stages] = strdup(name);
  return n_stages++;
}

static void on_block_run(unsigned int vcpu, void* userdata) {
  Block* b = userdata;
  if (b->marker >= 0 && b->marker != current_stage) {
    current_stage = b->marker;
    ++stage_entries[current_stage];
  }
  ++b->runs[vcpu < kMaxThreads ? vcpu : kMaxThreads - 1][current_stage];
}

static void on_translate(qemu_plugin_id_t id, struct qemu_plugin_tb* tb) {
  (void)id;
  const size_t n = qemu_plugin_tb_n_insns(tb);
  Block* b = calloc(1, sizeof(Block));
  b->vaddr = qemu_plugin_tb_vaddr(tb);
  b->n_insns = (uint32_t)n;
  b->marker = -1;
  b->bytes = malloc(kMaxBlockBytes);
  for (size_t i = 0; i < n; ++i) {
    const struct qemu_plugin_insn* insn = qemu_plugin_tb_get_insn(tb, i);
    const size_t size = qemu_plugin_insn_size(insn);
    if (b->n_bytes + size <= kMaxBlockBytes) memcpy(b->bytes + b->n_bytes, qemu_plugin_insn_data(insn), size);
    b->n_bytes += (uint32_t)size;
  }
  if (b->n_bytes > kMaxBlockBytes) b->n_bytes = 0; /* too long to keep: counted, not disassembled */
  const char* sym = n ? qemu_plugin_insn_symbol(qemu_plugin_tb_get_insn(tb, 0)) : NULL;
  b->symbol = sym ? strdup(sym) : "?";
  const size_t plen = strlen(marker_prefix);
  if (sym && strncmp(sym, marker_prefix, plen) == 0) b->marker = stage_index(sym + plen);
  b->next = blocks;
  blocks = b;
  qemu_plugin_register_vcpu_tb_exec_cb(tb, on_block_run, QEMU_PLUGIN_CB_NO_REGS, b);
}

static void write_profile(qemu_plugin_id_t id, void* userdata) {
  (void)id;
  (void)userdata;
  FILE* f = fopen(out_path, "w");
  if (!f) {
    fprintf(stderr, "tb_profile: cannot write %s\n", out_path);
    return;
  }
  fprintf(f, "stages");
  for (int i = 0; i < n_stages; ++i) fprintf(f, " %s:%" PRIu64, stage_names[i], stage_entries[i]);
  fprintf(f, "\n");
  /* One line per block and thread that ran it: address, instructions, bytes, function, thread,
     runs per stage. */
  for (const Block* b = blocks; b; b = b->next) {
    for (int t = 0; t < kMaxThreads; ++t) {
      int ran = 0;
      for (int i = 0; i < n_stages; ++i) ran |= b->runs[t][i] != 0;
      if (!ran) continue;
      fprintf(f, "%" PRIx64 " %u ", b->vaddr, b->n_insns);
      for (uint32_t i = 0; i < b->n_bytes; ++i) fprintf(f, "%02x", b->bytes[i]);
      if (!b->n_bytes) fprintf(f, "-");
      fprintf(f, " %s %d", b->symbol[0] ? b->symbol : "?", t);
      for (int i = 0; i < n_stages; ++i) fprintf(f, " %" PRIu64, b->runs[t][i]);
      fprintf(f, "\n");
    }
  }
  fclose(f);
}

__attribute__((visibility("default"))) int qemu_plugin_install(qemu_plugin_id_t id, const qemu_info_t* info,
                                                               int argc, char** argv) {
  (void)info;
  for (int i = 0; i < argc; ++i) {
    if (strncmp(argv[i], "out=", 4) == 0)
      snprintf(out_path, sizeof out_path, "%s", argv[i] + 4);
    else if (strncmp(argv[i], "marker=", 7) == 0)
      snprintf(marker_prefix, sizeof marker_prefix, "%s", argv[i] + 7);
    else {
      fprintf(stderr, "tb_profile: unknown argument %s (out=FILE, marker=PREFIX)\n", argv[i]);
      return 1;
    }
  }
  if (!out_path[0]) {
    fprintf(stderr, "tb_profile: out=FILE is required\n");
    return 1;
  }
  qemu_plugin_register_vcpu_tb_trans_cb(id, on_translate);
  qemu_plugin_register_atexit_cb(id, write_profile, NULL);
  return 0;
}
