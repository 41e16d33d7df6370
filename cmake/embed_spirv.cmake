# Writes OUT: a header with one uint32_t array per SPIR-V file in SPVS, named by IDENTS (script mode).
set(text "// Generated from GLSL at build time. Do not edit.\n#pragma once\n#include <cstdint>\n")
list(LENGTH SPVS n)
math(EXPR last "${n} - 1")
foreach(i RANGE ${last})
  list(GET SPVS ${i} spv)
  list(GET IDENTS ${i} ident)
  file(READ "${spv}" hex HEX)
  # SPIR-V on disk is little-endian: reverse the byte order of each 32-bit word.
  string(REGEX REPLACE "(..)(..)(..)(..)" "0x\\4\\3\\2\\1," words "${hex}")
  string(APPEND text "inline constexpr std::uint32_t ${ident}[] = {${words}};\n")
endforeach()
file(WRITE "${OUT}" "${text}")
