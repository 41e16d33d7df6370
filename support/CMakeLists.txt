# rtas_vk_support: the Vulkan bootstrap shared by the tests, the examples and bench_gpu (instance with optional
# validation, device pick, features through rtas::vk::make_feature_chain, device and queue, submit-and-wait,
# buffers). Development only: not part of rtas::rtas, never installed. Links no loader: every call goes through
# the vkGetInstanceProcAddr its user passes (volk's or the plain loader's).
#
# rtas_add_vk_support(<name>) builds one more copy, for users whose rtas configuration differs (the examples'
# rtas_config.hpp): its user links the configuration target to it, so that the bootstrap and its user read the
# same RTAS_ASSERT (one definition of every inline rtas function).
function(rtas_add_vk_support name)
  add_library(${name} STATIC "${CMAKE_CURRENT_FUNCTION_LIST_DIR}/vk_support.cpp" "${CMAKE_CURRENT_FUNCTION_LIST_DIR}/rtas_support/vk_support.hpp")
  target_include_directories(${name} PUBLIC "${CMAKE_CURRENT_FUNCTION_LIST_DIR}")
  target_link_libraries(${name} PUBLIC rtas::rtas PRIVATE $<TARGET_NAME_IF_EXISTS:rtas_warnings>)
  # Its own calls never reach a global prototype.
  target_compile_definitions(${name} PRIVATE VK_NO_PROTOTYPES)
endfunction()
rtas_add_vk_support(rtas_vk_support)
