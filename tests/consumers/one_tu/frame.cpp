// A translation unit that uses the manager for a whole frame: what an engine's render-loop file compiles. With
// RTAS_ONE_TU_EXTERN defined it declares the manager's instantiation extern (rtas_manager.cpp defines it once).
#include "one_tu.hpp"

#ifdef RTAS_ONE_TU_EXTERN
extern template class rtas::vk::basic_manager<>;
#endif

namespace one_tu {

bool render_frame(rtas::vk::manager& rt, VkCommandBuffer cmd, std::uint64_t frame, const draw_list& draw) {
    if (!rt.begin_frame(frame, frame > 2 ? frame - 2 : 0)) return false;
    for (const object& o : draw.objects) (void)rt.request(*o.mesh);
    const rtas::vk::pump_report built = rt.pump(cmd);
    auto tlas = rt.build_tlas(cmd, draw);
    return tlas && !built.first_error;
}

} // namespace one_tu
