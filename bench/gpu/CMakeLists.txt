# bench/gpu: bench_gpu, the GPU benchmark (BLAS batching, TLAS rebuild vs update, compaction, ray-query throughput,
# the retained TLAS: library CPU per frame against the GPU, the GPU-time budget against fixed triangle budgets,
# streaming strategies).
# Works as a subdirectory of the rtas project (add_subdirectory(gpu) from bench/) and standalone:
#   cmake -S bench/gpu -B build/bench-gpu-cmake && cmake --build build/bench-gpu-cmake -j2
# Vulkan is loaded at run time through volk (header-only, VOLK_IMPLEMENTATION in bench_gpu.cpp): no link-time
# dependency on libvulkan. For a binary to carry to another machine, use bench/gpu/build_portable.sh (or set
# RTAS_BENCH_GPU_PORTABLE=ON: static libstdc++/libgcc).
cmake_minimum_required(VERSION 3.25)

if(NOT TARGET rtas::rtas)
  project(rtas_bench_gpu LANGUAGES CXX)
  find_package(Vulkan REQUIRED)
  add_library(rtas_bench_gpu_rtas INTERFACE)
  add_library(rtas::rtas ALIAS rtas_bench_gpu_rtas)
  target_compile_features(rtas_bench_gpu_rtas INTERFACE cxx_std_20)
  target_include_directories(rtas_bench_gpu_rtas INTERFACE "${CMAKE_CURRENT_SOURCE_DIR}/../../include")
  target_link_libraries(rtas_bench_gpu_rtas INTERFACE Vulkan::Headers)
endif()
if(NOT TARGET rtas_vk_support) # standalone: the shared Vulkan bootstrap, built here
  add_subdirectory("${CMAKE_CURRENT_SOURCE_DIR}/../../support" "${CMAKE_CURRENT_BINARY_DIR}/rtas_support")
endif()

option(RTAS_BENCH_GPU_PORTABLE "Link bench_gpu with -static-libstdc++ -static-libgcc" OFF)

find_path(RTAS_VOLK_INCLUDE_DIR volk.h REQUIRED)
find_program(RTAS_BENCH_GLSLANG NAMES glslangValidator glslang REQUIRED)

set(gen_dir "${CMAKE_CURRENT_BINARY_DIR}/bench_gpu_gen")
# The tracing kernels of section 4: trace.comp (ray query) and trace.rgen/.rmiss/.rchit (ray-tracing pipeline), each
# compiled into a header of SPIR-V words (bench_trace_spv, bench_trace_rgen_spv, ...); build_portable.sh does the same.
set(bench_gpu_spv_headers)
foreach(stage comp rgen rmiss rchit)
  if(stage STREQUAL "comp")
    set(var bench_trace_spv)
  else()
    set(var bench_trace_${stage}_spv)
  endif()
  add_custom_command(OUTPUT "${gen_dir}/${var}.h"
    COMMAND "${CMAKE_COMMAND}" -E make_directory "${gen_dir}"
    COMMAND "${RTAS_BENCH_GLSLANG}" -V --target-env vulkan1.2 --quiet --vn ${var}
            -o "${gen_dir}/${var}.h" "${CMAKE_CURRENT_SOURCE_DIR}/trace.${stage}"
    DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/trace.${stage}" "${CMAKE_CURRENT_SOURCE_DIR}/trace_rays.glsl"
    COMMENT "glslang bench/gpu/trace.${stage}" VERBATIM)
  list(APPEND bench_gpu_spv_headers "${gen_dir}/${var}.h")
endforeach()

# The device section's compute pass (device_instances.comp), which includes rtas/instances.glsl from shaders/.
set(rtas_bench_shaders_dir "${CMAKE_CURRENT_SOURCE_DIR}/../../shaders")
add_custom_command(OUTPUT "${gen_dir}/bench_device_instances_spv.h"
  COMMAND "${CMAKE_COMMAND}" -E make_directory "${gen_dir}"
  COMMAND "${RTAS_BENCH_GLSLANG}" -V --target-env vulkan1.2 --quiet --vn bench_device_instances_spv
          -I${rtas_bench_shaders_dir} -o "${gen_dir}/bench_device_instances_spv.h"
          "${CMAKE_CURRENT_SOURCE_DIR}/device_instances.comp"
  DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/device_instances.comp" "${rtas_bench_shaders_dir}/rtas/instances.glsl"
  COMMENT "glslang bench/gpu/device_instances.comp" VERBATIM)
list(APPEND bench_gpu_spv_headers "${gen_dir}/bench_device_instances_spv.h")

# One file per section (bench_gpu.hpp: what they share; bench_gpu.cpp: options, device, main).
set(bench_gpu_sources bench_gpu.cpp blas.cpp tlas.cpp compaction.cpp trace.cpp retained.cpp frame.cpp device.cpp
  budget.cpp)
add_executable(bench_gpu ${bench_gpu_sources} bench_gpu.hpp ${bench_gpu_spv_headers})
target_include_directories(bench_gpu PRIVATE "${gen_dir}" "${RTAS_VOLK_INCLUDE_DIR}")
target_link_libraries(bench_gpu PRIVATE rtas::rtas rtas_vk_support ${CMAKE_DL_LIBS})
if(TARGET rtas_warnings)
  target_link_libraries(bench_gpu PRIVATE rtas_warnings)
endif()
if(RTAS_BENCH_GPU_PORTABLE)
  target_compile_definitions(bench_gpu PRIVATE RTAS_BENCH_PORTABLE)
  target_link_options(bench_gpu PRIVATE -static-libstdc++ -static-libgcc)
endif()
