#!/usr/bin/env bash
# Builds bench_gpu as a portable binary for a machine that has only the Vulkan loader (libvulkan.so.1):
# libstdc++ and libgcc linked statically, Vulkan loaded at run time through volk (dlopen), no validation layer
# needed. Output: build/bench-gpu/bench_gpu (run from the repository root, or from anywhere: paths are resolved).
#   bench/gpu/build_portable.sh [extra g++ flags...]
# Built on Debian 12 the binary needs glibc >= 2.35 (libgcc's unwinder uses _dl_find_object). LIBGCC=shared links
# libgcc_s.so.1 dynamically instead (present wherever glibc is), which lowers that to glibc 2.34.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
out="${RTAS_BENCH_OUT:-$root/build/bench-gpu}" # RTAS_BENCH_OUT: another output folder
mkdir -p "$out"
glslang="$(command -v glslangValidator || true)"
if [[ -z "$glslang" ]]; then echo "build_portable.sh: glslangValidator not found" >&2; exit 1; fi
# The tracing kernels (the same list as CMakeLists.txt): ray query (trace.comp) and the ray-tracing pipeline.
for stage in comp rgen rmiss rchit; do
  var=bench_trace_${stage}_spv; [[ $stage == comp ]] && var=bench_trace_spv
  "$glslang" -V --target-env vulkan1.2 --quiet --vn "$var" -o "$out/$var.h" "$root/bench/gpu/trace.$stage"
done
# The device section's compute pass, which includes rtas/instances.glsl.
"$glslang" -V --target-env vulkan1.2 --quiet --vn bench_device_instances_spv -I"$root/shaders" \
  -o "$out/bench_device_instances_spv.h" "$root/bench/gpu/device_instances.comp"
# The sections of bench_gpu (the same list as CMakeLists.txt) and the shared Vulkan bootstrap (support/,
# rtas_vk_support in CMake) in one link.
sources=()
for f in bench_gpu blas tlas compaction trace retained frame device budget; do sources+=("$root/bench/gpu/$f.cpp"); done
"${CXX:-g++}" -O2 -std=c++20 -DNDEBUG -Wall -Wextra -I"$root/include" -I"$root/support" -I"$out" \
  "${sources[@]}" "$root/support/vk_support.cpp" -o "$out/bench_gpu" \
  -DRTAS_BENCH_PORTABLE -static-libstdc++ $([[ "${LIBGCC:-static}" == shared ]] || echo -static-libgcc) -ldl "$@"
echo "built $out/bench_gpu"
echo "dynamic dependencies:"; (ldd "$out/bench_gpu" || true) | sed 's/^/  /'
echo "newest glibc symbol version needed: $(objdump -T "$out/bench_gpu" | grep -o 'GLIBC_[0-9.]*' | sort -uV | tail -1)"
