# Development-only settings: warnings, shader compilation and embedding. Never applied to consumers of rtas::rtas.
add_library(rtas_warnings INTERFACE)
if(MSVC)
  target_compile_options(rtas_warnings INTERFACE /W4 $<$<BOOL:${RTAS_WERROR}>:/WX>)
else()
  target_compile_options(rtas_warnings INTERFACE -Wall -Wextra -Wpedantic -Wshadow -Wconversion -Wno-sign-conversion
    $<$<BOOL:${RTAS_WERROR}>:-Werror>)
endif()

find_program(GLSLANG_VALIDATOR NAMES glslangValidator glslang REQUIRED)

# rtas_embed_shaders(<target> <glsl files...>): compiles each GLSL file to SPIR-V (Vulkan 1.2, SPIR-V 1.5) in the
# build tree and generates <target>_shaders.hpp with one `inline constexpr uint32_t <name>_spv[]` per shader, so
# no SPIR-V is ever committed. Shaders may #include files from shaders/.
function(rtas_embed_shaders target)
  set(gen_dir "${CMAKE_CURRENT_BINARY_DIR}/${target}_shaders")
  set(header "${gen_dir}/${target}_shaders.hpp")
  set(spvs)
  foreach(src IN LISTS ARGN)
    get_filename_component(abs "${src}" ABSOLUTE)
    get_filename_component(name "${src}" NAME)
    string(MAKE_C_IDENTIFIER "${name}" ident)
    set(spv "${gen_dir}/${name}.spv")
    add_custom_command(OUTPUT "${spv}"
      COMMAND "${GLSLANG_VALIDATOR}" -V --target-env vulkan1.2 -I${PROJECT_SOURCE_DIR}/shaders
              --quiet --depfile "${spv}.d" -o "${spv}" "${abs}"
      DEPENDS "${abs}" ${rtas_shader_includes}
      DEPFILE "${spv}.d"
      COMMENT "glslang ${name}" VERBATIM)
    list(APPEND spvs "${spv}")
    list(APPEND idents "${ident}")
  endforeach()
  add_custom_command(OUTPUT "${header}"
    COMMAND "${CMAKE_COMMAND}" -DOUT=${header} "-DSPVS=${spvs}" "-DIDENTS=${idents}"
            -P "${PROJECT_SOURCE_DIR}/cmake/embed_spirv.cmake"
    DEPENDS ${spvs} "${PROJECT_SOURCE_DIR}/cmake/embed_spirv.cmake" VERBATIM)
  add_custom_target(${target}_spirv DEPENDS "${header}")
  add_dependencies(${target} ${target}_spirv)
  target_include_directories(${target} PRIVATE "${gen_dir}")
endfunction()

# The lavapipe ICD manifest GPU tests and examples run on (Debian: lvp_icd.json; some distributions add the arch).
set(_rtas_lvp_default "/usr/share/vulkan/icd.d/lvp_icd.json")
if(NOT EXISTS "${_rtas_lvp_default}" AND EXISTS "/usr/share/vulkan/icd.d/lvp_icd.x86_64.json")
  set(_rtas_lvp_default "/usr/share/vulkan/icd.d/lvp_icd.x86_64.json")
endif()
set(RTAS_LVP_ICD "${_rtas_lvp_default}" CACHE FILEPATH "lavapipe ICD manifest used by GPU tests and examples")

file(GLOB rtas_shader_includes CONFIGURE_DEPENDS "${PROJECT_SOURCE_DIR}/shaders/rtas/*.glsl")
