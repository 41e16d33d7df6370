# rtas_vk_support: the Vulkan bootstrap shared by the tests, the examples and bench_gpu (instance with optional
# validation, device pick, features through rtas::vk::make_feature_chain, device and queue, submit-and-wait,
# buffers). Development only: not part of rtas::rtas, never installed. Links no loader: every call goes through
# the vkGetInstanceProcAddr its user passes (volk's or the plain loader's).
add_library(rtas_vk_support STATIC vk_support.cpp rtas_support/vk_support.hpp)
target_include_directories(rtas_vk_support PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}")
target_link_libraries(rtas_vk_support PUBLIC rtas::rtas PRIVATE $<TARGET_NAME_IF_EXISTS:rtas_warnings>)
# Its own calls never reach a global prototype.
target_compile_definitions(rtas_vk_support PRIVATE VK_NO_PROTOTYPES)
