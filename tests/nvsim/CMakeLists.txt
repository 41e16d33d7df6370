# VK_LAYER_RTAS_nvsim (nvsim.cpp says what it fakes and why): a layer under the validation layer that gives lavapipe
# the NVIDIA H100/H200's properties. Built as a module with its two manifests in this build directory:
#   explicit_layer.d/VkLayer_rtas_nvsim.json                  the layer itself (found through VK_ADD_LAYER_PATH)
#   data/vulkan/implicit_layer.d/VkLayer_rtas_nvsim_meta.json  an implicit meta layer ordering [validation, nvsim]
#                                                              (found through XDG_DATA_HOME)
# The meta layer is what puts nvsim below validation: VK_INSTANCE_LAYERS would put it above (validation would judge
# lavapipe's real properties) and makes the loader warn, which the fixture counts as a validation message.
# Sets RTAS_NVSIM_ENVIRONMENT in the parent scope: the ctest ENVIRONMENT of a gpu.<test>.nvsim entry.
add_library(rtas_nvsim_layer MODULE nvsim.cpp)
target_link_libraries(rtas_nvsim_layer PRIVATE Vulkan::Headers rtas_warnings ${CMAKE_DL_LIBS})
target_compile_features(rtas_nvsim_layer PRIVATE cxx_std_20)
target_compile_definitions(rtas_nvsim_layer PRIVATE VK_NO_PROTOTYPES)
set_target_properties(rtas_nvsim_layer PROPERTIES CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON
  OUTPUT_NAME VkLayer_rtas_nvsim)

set(layer_dir "${CMAKE_CURRENT_BINARY_DIR}/explicit_layer.d")
set(data_home "${CMAKE_CURRENT_BINARY_DIR}/data")
file(GENERATE OUTPUT "${layer_dir}/VkLayer_rtas_nvsim.json" INPUT VkLayer_rtas_nvsim.json.in)
file(GENERATE OUTPUT "${data_home}/vulkan/implicit_layer.d/VkLayer_rtas_nvsim_meta.json"
  INPUT VkLayer_rtas_nvsim_meta.json.in)

# NODEVICE_SELECT: Mesa's device_select implicit layer would sit below nvsim and recurse through its
# vkGetInstanceProcAddr. RTAS_EXPECT_NVSIM: the fixture fails unless it sees the faked properties (a silently
# unloaded layer would make the entries plain reruns). The NVSIM_* values are the NVIDIA machine's.
set(RTAS_NVSIM_ENVIRONMENT
  "VK_ADD_LAYER_PATH=${layer_dir}" "XDG_DATA_HOME=${data_home}" "NODEVICE_SELECT=1"
  "NVSIM_SCRATCH_ALIGN=128" "NVSIM_BASE_ALIGN=64" "NVSIM_HANDLE_ALIGN=32" "NVSIM_AS_INFLATE=25" "NVSIM_MEMTYPES=1"
  "RTAS_EXPECT_NVSIM=1"
  PARENT_SCOPE)
