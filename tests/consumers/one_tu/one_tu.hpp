#ifndef RTAS_CONSUMER_ONE_TU_HPP
#define RTAS_CONSUMER_ONE_TU_HPP

// The engine's own types, shared by the files of the one-TU consumer.
#include <rtas/vulkan/manager.hpp>

#include <cstdint>
#include <vector>

namespace one_tu {

struct mesh {
    std::uint64_t id = 0;
    std::vector<rtas::surface_desc> surfaces;
};
struct object {
    const one_tu::mesh* mesh = nullptr;
    rtas::transform3x4 transform = rtas::identity_transform;
};
struct draw_list {
    std::vector<object> objects;
};

bool render_frame(rtas::vk::manager& rt, VkCommandBuffer cmd, std::uint64_t frame, const draw_list& draw);

} // namespace one_tu

#endif // RTAS_CONSUMER_ONE_TU_HPP
