/* What the firmware image carries besides code: the model and, for the demo's self-test, the
 * camera frames it replays and the outputs they must give. The build passes the files' paths
 * (CMakeLists.txt: FIRMWARE_*_FILE, and OBJECT_DEPENDS so that a changed file relinks). */
#include "embed.h"

DVO_EMBED(dvo_fw_model, FIRMWARE_MODEL_FILE);
DVO_EMBED(dvo_fw_frame0, FIRMWARE_FRAME0_FILE);
DVO_EMBED(dvo_fw_frame1, FIRMWARE_FRAME1_FILE);
DVO_EMBED(dvo_fw_frame2, FIRMWARE_FRAME2_FILE);
DVO_EMBED(dvo_fw_expected, FIRMWARE_EXPECTED_FILE);
