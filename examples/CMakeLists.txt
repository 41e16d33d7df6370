# The rtas examples. They load Vulkan through the PLAIN LOADER (Vulkan::Vulkan; the tests use volk), enable
# validation with synchronization validation when the layer is installed, and exit non-zero on any message.
#   rtas_hello              the minimal story: member-detected meshes, two frames in flight, a 4x4 ray grid
#   rtas_streaming_shadows  the main demo: hundreds of meshes stream in under a budget, the three shadow modes
#   rtas_engine_adapter     a seed-shaped engine plugged in by specialising mesh_traits / draw_traits from outside
#   rtas_custom_allocator   rtas on the engine's own (VMA-shaped) allocator through an rtas::vk::allocator adapter
#   rtas_gpu_culling        GPU-written instances: a culling compute pass writes the TLAS input through
#                           rtas/instances.glsl; its traced image must match the CPU draw-list path's
find_package(Vulkan REQUIRED) # the plain loader (Vulkan::Vulkan)
find_package(glm QUIET CONFIG)
find_path(RTAS_STB_INCLUDE_DIR stb_image_write.h PATH_SUFFIXES stb REQUIRED)

# The examples' rtas configuration (config/rtas_config.hpp, found by rtas/config.hpp's __has_include hook), for
# the examples and for their own build of the shared bootstrap alike: one RTAS_ASSERT in every translation unit.
add_library(rtas_example_config INTERFACE)
target_include_directories(rtas_example_config INTERFACE "${CMAKE_CURRENT_SOURCE_DIR}/config")
rtas_add_vk_support(rtas_example_support)
target_link_libraries(rtas_example_support PUBLIC rtas_example_config)

function(rtas_example name src)
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE rtas::rtas rtas_example_support rtas_warnings Vulkan::Vulkan)
  target_include_directories(${name} PRIVATE "${CMAKE_CURRENT_SOURCE_DIR}")
  if(TARGET glm::glm)
    target_link_libraries(${name} PRIVATE glm::glm)
  endif()
  if(ARGN)
    rtas_embed_shaders(${name} ${ARGN})
  endif()
endfunction()

rtas_example(rtas_hello hello.cpp ${CMAKE_CURRENT_SOURCE_DIR}/shaders/hello.comp)
rtas_example(rtas_streaming_shadows streaming_shadows.cpp ${CMAKE_CURRENT_SOURCE_DIR}/shaders/render.comp
  ${CMAKE_CURRENT_SOURCE_DIR}/shaders/csm.comp)
target_include_directories(rtas_streaming_shadows SYSTEM PRIVATE "${RTAS_STB_INCLUDE_DIR}")
rtas_example(rtas_engine_adapter engine_adapter/engine_adapter.cpp)
rtas_example(rtas_custom_allocator custom_allocator.cpp ${CMAKE_CURRENT_SOURCE_DIR}/shaders/hello.comp)
rtas_example(rtas_gpu_culling gpu_culling.cpp ${CMAKE_CURRENT_SOURCE_DIR}/shaders/gpu_culling_cull.comp
  ${CMAKE_CURRENT_SOURCE_DIR}/shaders/gpu_culling_trace.comp)

# Each example under ctest on lavapipe, small enough to finish in seconds; any validation message fails it.
if(RTAS_BUILD_TESTS)
  add_test(NAME example.hello COMMAND rtas_hello)
  add_test(NAME example.streaming_shadows
    COMMAND rtas_streaming_shadows --out "${CMAKE_CURRENT_BINARY_DIR}/streaming_shadows_out"
            --width 160 --height 90 --frames 30)
  add_test(NAME example.engine_adapter COMMAND rtas_engine_adapter)
  add_test(NAME example.custom_allocator COMMAND rtas_custom_allocator)
  add_test(NAME example.gpu_culling COMMAND rtas_gpu_culling --width 96 --height 64 --frames 24)
  add_test(NAME example.gpu_culling.3_in_flight
    COMMAND rtas_gpu_culling --width 96 --height 64 --frames 24 --frames-in-flight 3)
  set_tests_properties(example.hello example.streaming_shadows example.engine_adapter example.custom_allocator
    example.gpu_culling example.gpu_culling.3_in_flight PROPERTIES
    LABELS "gpu;example" TIMEOUT 60
    ENVIRONMENT "VK_DRIVER_FILES=${RTAS_LVP_ICD};VK_ICD_FILENAMES=${RTAS_LVP_ICD}")
endif()
