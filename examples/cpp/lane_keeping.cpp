// lane_keeping SERVICE [STEPS]: examples/c/lane_keeping.c through carpool.hpp.
//
// Connects to `carpool serve --service SERVICE`, resets every env with seed 0, steers each
// with action = clamp(-(0.5 * e_y_m + 1.0 * e_psi_rad), -1, 1) (float32) for STEPS steps
// (default 1000), and prints the sum of every reward (double, step by step, env by env in
// index order) with %.17g as its last line. Exits 0, or 1 with the error on stderr.
#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <exception>
#include <vector>

#include "carpool.hpp"

int main(int argc, char **argv) {
    if (argc < 2 || argc > 3) {
        std::fprintf(stderr, "usage: %s SERVICE [STEPS]\n", argv[0]);
        return 2;
    }
    long steps = argc == 3 ? std::strtol(argv[2], nullptr, 10) : 1000;
    if (steps < 0) {
        std::fprintf(stderr, "lane_keeping_cpp: STEPS must be >= 0, got %s\n", argv[2]);
        return 2;
    }
    try {
        carpool::Client client = carpool::Client::connect(argv[1]);
        if (client.action_dim() != 1) {
            std::fprintf(stderr, "lane_keeping_cpp: the server's task does not have one action\n");
            return 1;
        }
        const std::size_t ey = client.obs_index("e_y_m"), epsi = client.obs_index("e_psi_rad");
        const std::size_t n = client.num_envs(), d = client.obs_dim();
        std::vector<float> actions(n);
        std::span<const float> obs = client.reset(0);
        double total = 0.0;
        for (long t = 0; t < steps; t++) {
            for (std::size_t i = 0; i < n; i++) {
                float u = -(0.5f * obs[i * d + ey] + 1.0f * obs[i * d + epsi]);
                actions[i] = u < -1.0f ? -1.0f : (u > 1.0f ? 1.0f : u);
            }
            carpool::StepResult r = client.step(actions);
            for (float rew : r.reward) {
                total += static_cast<double>(rew);
            }
            obs = r.obs; // valid until the next call on the client
        }
        client.close();
        std::printf("%.17g\n", total);
        return 0;
    } catch (const carpool::Error &e) {
        std::fprintf(stderr, "lane_keeping_cpp: %s: %s\n", e.status_name(), e.what());
    } catch (const std::exception &e) {
        std::fprintf(stderr, "lane_keeping_cpp: %s\n", e.what());
    }
    return 1;
}
