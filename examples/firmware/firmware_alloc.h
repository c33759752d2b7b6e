/* Heap allocations counted so far (alloc_count.c, test builds only: FIRMWARE_COUNT_ALLOCATIONS). */
#ifndef DVO_FIRMWARE_ALLOC_H
#define DVO_FIRMWARE_ALLOC_H
unsigned long firmware_allocations(void);
#endif
