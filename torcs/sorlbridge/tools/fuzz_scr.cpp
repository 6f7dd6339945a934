// Fuzz the SCR parsers with random and mutated messages (build: make -C torcs/sorlbridge fuzz).
// Run under AddressSanitizer/UBSan; exits non-zero on a crash or a contract violation.
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <random>
#include <string>

#include "../src/scr.h"

int main(int argc, char** argv) {
    long iters = argc > 1 ? std::atol(argv[1]) : 2000000;
    std::mt19937_64 rng(12345);
    const char* seeds[] = {
        "(accel 1)(brake 0)(gear 1)(steer -0.5)(clutch 0)(focus 0)(meta 0)(step 12)",
        "(accel 0.3)(gear 0)(autogear 1)(step 0)",
        "SCR(init -90 -75 -60 -45 -30 -20 -15 -10 -5 0 5 10 15 20 30 45 60 75 90)",
        "championship2010 1(init -45 0 45)",
        "(meta 1)",
    };
    const char alphabet[] = "()0123456789.-+eE acelstrbkgmiunpfoSCR\t\n\0\xff";
    std::string m;
    long ok_action = 0, ok_init = 0;
    char out[sorl::kMaxDatagram];
    for (long it = 0; it < iters; ++it) {
        int mode = static_cast<int>(rng() % 3);
        if (mode == 0) {  // random bytes
            m.assign(rng() % 600, '\0');
            for (char& c : m) c = static_cast<char>(rng());
        } else {  // mutate a seed
            m = seeds[rng() % 5];
            int edits = 1 + static_cast<int>(rng() % 6);
            for (int e = 0; e < edits; ++e) {
                size_t pos = m.empty() ? 0 : rng() % (m.size() + 1);
                char c = alphabet[rng() % (sizeof alphabet - 1)];
                switch (rng() % 4) {
                    case 0: m.insert(pos, 1, c); break;
                    case 1: if (pos < m.size()) m.erase(pos, 1); break;
                    case 2: if (pos < m.size()) m[pos] = c; break;
                    default: m.insert(pos, std::string(rng() % 3000, c)); break;
                }
            }
        }
        sorl::Action a;
        if (sorl::parse_action(m.data(), m.size(), &a)) {
            ++ok_action;
            if (!(a.accel >= 0 && a.accel <= 1 && a.brake >= 0 && a.brake <= 1 && a.steer >= -1 &&
                  a.steer <= 1 && a.gear >= -1 && a.gear <= 6 && std::isfinite(a.clutch))) {
                std::fprintf(stderr, "contract violation on %s\n", m.c_str());
                return 1;
            }
        }
        double ang[sorl::kNumRanges];
        if (sorl::parse_init(m.data(), m.size(), ang)) {
            ++ok_init;
            for (double v : ang)
                if (!(v >= -180 && v <= 180)) return 1;
        }
        sorl::looks_like_init(m.data(), m.size());
    }
    sorl::Observation o;
    o.angle = NAN;
    o.x = INFINITY;
    size_t n = sorl::format_observation(o, out, sizeof out);
    if (n == 0 || std::strstr(out, "nan") || std::strstr(out, "inf")) return 1;
    std::printf("fuzz_scr: %ld inputs, %ld parsed as actions, %ld as inits, no crash\n", iters,
                ok_action, ok_init);
    return 0;
}
