// The tests load Vulkan through volk (the examples use the plain loader), so rtas is shown working both ways.
#define VOLK_IMPLEMENTATION
#include <volk.h>
