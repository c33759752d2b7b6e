/* Linking a file into the firmware image: no filesystem, no generated C array.
 *
 *   DVO_EMBED(my_model, "/abs/path/model.dvo");   in one .c file of the image
 *   DVO_EMBED_DECLARE(my_model);                  where it is used: my_model[], my_model_end[]
 *
 * The assembler copies the file's bytes (.incbin) into a read-only section of its own, aligned to
 * DVO_ALIGNMENT (64), which dvo_model_open_memory requires. The model is then opened in place: it
 * stays in flash / .rodata, weights are read from there, nothing is copied into RAM.
 * Works with any GNU-assembler toolchain (gcc, clang; x86-64, aarch64, armhf, riscv): the
 * directive syntax below avoids '@', which starts a comment in Arm assembly. The including build
 * must tell the build system that the object depends on the file (CMake: OBJECT_DEPENDS).
 */
#ifndef DVO_FIRMWARE_EMBED_H
#define DVO_FIRMWARE_EMBED_H

#include "dvo/dvo.h"

#define DVO_EMBED_STR_(x) #x
#define DVO_EMBED_STR(x) DVO_EMBED_STR_(x)

#define DVO_EMBED(sym, path)                                   \
  __asm__(".pushsection .rodata." #sym ",\"a\",%progbits\n"    \
          ".balign " DVO_EMBED_STR(DVO_ALIGNMENT) "\n"         \
          ".globl " #sym "\n"                                  \
          ".type " #sym ", %object\n" #sym ":\n"                \
          ".incbin \"" path "\"\n"                             \
          ".globl " #sym "_end\n" #sym "_end:\n"               \
          ".size " #sym ", " #sym "_end - " #sym "\n"          \
          ".popsection\n")

#define DVO_EMBED_DECLARE(sym) \
  extern const unsigned char sym[]; \
  extern const unsigned char sym##_end[]

#define DVO_EMBED_SIZE(sym) ((size_t)(sym##_end - sym))

#endif /* DVO_FIRMWARE_EMBED_H */
