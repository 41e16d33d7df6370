// The one-TU consumer: links frame.cpp (manager instantiation declared extern) against rtas_manager.cpp (the one
// explicit instantiation), and checks that the engine's rtas_config.hpp routed RTAS_ASSERT. Needs no device: the
// link proves the pattern, the assert check proves the hook.
#include <cstdio>

#include "one_tu.hpp"

int main() {
    rtas::result<int> r = 1;
    (void)r.error(); // misuse: the engine's RTAS_ASSERT counts it instead of aborting
    if (one_tu::assert_failures != 1) return 1;
    bool (*frame)(rtas::vk::manager&, VkCommandBuffer, std::uint64_t, const one_tu::draw_list&) = one_tu::render_frame;
    if (frame == nullptr) return 1;
    std::puts("rtas one-TU consumer ok");
    return 0;
}
