// A consumer of rtas: every public header compiles in a project that only links rtas::rtas (no loader).
#include <rtas/rtas.hpp>

#include <cstdio>

int main() {
    static_assert(RTAS_VERSION_MAJOR == 0);
    rtas::result<int> ok = 42;
    rtas::result<int> bad = rtas::make_error(rtas::errc::invalid_argument, "consumer check");
    if (!ok || *ok != 42 || bad || bad.code() != rtas::errc::invalid_argument) return 1;
    std::error_code ec = rtas::errc::not_ready;
    if (ec.category().name() != std::string_view("rtas")) return 1;
    std::puts("rtas consumer ok");
    return 0;
}
