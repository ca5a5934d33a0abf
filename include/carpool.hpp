// carpool.hpp: a header-only C++20 face of carpool.h (the C API of carpool's
// shared-memory client). Same ABI, same library: link exactly as for C (docs/c-api.md).
//
//   carpool::Client c = carpool::Client::connect("my-service");
//   std::span<const float> obs = c.reset(0);
//   carpool::StepResult r = c.step(actions);       // views valid until the next call on c
//
// Every failure throws carpool::Error (its what() is the library's message, status() the
// carpool_status). A Client is move-only and frees its connection in its destructor.
#ifndef CARPOOL_HPP
#define CARPOOL_HPP

#include <cstddef>
#include <cstdint>
#include <span>
#include <stdexcept>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "carpool.h"

namespace carpool {

/// A failed call: the library's message and its status.
class Error : public std::runtime_error {
  public:
    Error(carpool_status status, const std::string &message) : std::runtime_error(message), status_(status) {}
    /// The status the call returned.
    carpool_status status() const noexcept { return status_; }
    /// Its name, e.g. "CARPOOL_STATUS_TIMEOUT".
    const char *status_name() const noexcept { return carpool_status_name(static_cast<int32_t>(status_)); }

  private:
    carpool_status status_;
};

/// The outputs of a step or a step-envs, viewing the reply in place: valid until the next
/// call on the client that returned them. Row k is env first_env + k.
struct StepResult {
    std::size_t first_env = 0;                ///< first env of the rows
    std::size_t num_envs = 0;                 ///< rows R
    std::size_t obs_dim = 0;                  ///< D
    std::size_t n_terms = 0;                  ///< T
    std::span<const float> obs;               ///< R × D
    std::span<const float> reward;            ///< R
    std::span<const std::uint8_t> terminated; ///< R, 0/1
    std::span<const std::uint8_t> truncated;  ///< R, 0/1
    std::span<const float> terms;             ///< R × T
    std::span<const std::uint8_t> status;     ///< R task status bits
    std::span<const float> final_obs;         ///< R × D in SAME_STEP mode, else empty

    explicit StepResult(const carpool_step_result &r)
        : first_env(r.first_env), num_envs(r.num_envs), obs_dim(r.obs_dim), n_terms(r.n_terms),
          obs(r.obs, r.num_envs * r.obs_dim), reward(r.reward, r.num_envs), terminated(r.terminated, r.num_envs),
          truncated(r.truncated, r.num_envs), terms(r.terms, r.num_envs * r.n_terms), status(r.status, r.num_envs),
          final_obs(r.final_obs, r.final_obs ? r.num_envs * r.obs_dim : 0) {}
};

/// A connection to `carpool serve` (move-only; freed in the destructor).
class Client {
  public:
    /// Connects to the server on `service` (throws Error on failure).
    static Client connect(const std::string &service,
                          const carpool_connect_options &options = carpool_connect_options_default()) {
        carpool_client *c = nullptr;
        carpool_status st = carpool_connect(service.c_str(), &options, &c);
        if (st != CARPOOL_STATUS_OK) {
            throw Error(st, carpool_last_error());
        }
        return Client(c);
    }

    Client(Client &&other) noexcept : c_(std::exchange(other.c_, nullptr)), spec_(other.spec_) {}
    Client &operator=(Client &&other) noexcept {
        if (this != &other) {
            carpool_client_free(c_);
            c_ = std::exchange(other.c_, nullptr);
            spec_ = other.spec_;
        }
        return *this;
    }
    Client(const Client &) = delete;
    Client &operator=(const Client &) = delete;
    ~Client() { carpool_client_free(c_); }

    /// The server's spec (its pointers valid while this client lives).
    const carpool_spec &spec() const noexcept { return spec_; }
    std::size_t num_envs() const noexcept { return spec_.num_envs; }
    std::size_t obs_dim() const noexcept { return spec_.obs_dim; }
    std::size_t action_dim() const noexcept { return spec_.action_dim; }
    std::span<const char *const> obs_names() const noexcept { return {spec_.obs_names, spec_.obs_dim}; }
    std::span<const char *const> action_names() const noexcept { return {spec_.action_names, spec_.action_dim}; }
    std::span<const char *const> reward_terms() const noexcept { return {spec_.reward_terms, spec_.n_terms}; }
    std::span<const char *const> param_names() const noexcept { return {spec_.param_names, spec_.n_params}; }

    /// The column of observation `name` (throws std::out_of_range if the server has none).
    std::size_t obs_index(std::string_view name) const {
        for (std::size_t j = 0; j < spec_.obs_dim; j++) {
            if (name == spec_.obs_names[j]) {
                return j;
            }
        }
        throw std::out_of_range("the server has no observation named " + std::string(name));
    }

    /// Resets every env (or those whose `mask` byte is nonzero) with base seed `seed`;
    /// returns the N × D observations (valid until the next call).
    std::span<const float> reset(std::uint64_t seed, std::span<const std::uint8_t> mask = {}) {
        const float *obs = nullptr;
        check(carpool_client_reset(c_, seed, mask.data(), mask.size(), &obs));
        return {obs, spec_.num_envs * spec_.obs_dim};
    }
    /// Resets with one seed per env (N seeds).
    std::span<const float> reset_per_env(std::span<const std::uint64_t> seeds,
                                         std::span<const std::uint8_t> mask = {}) {
        const float *obs = nullptr;
        check(carpool_client_reset_per_env(c_, seeds.data(), seeds.size(), mask.data(), mask.size(), &obs));
        return {obs, spec_.num_envs * spec_.obs_dim};
    }
    /// Resets continuing each env's random stream.
    std::span<const float> reset_continue(std::span<const std::uint8_t> mask = {}) {
        const float *obs = nullptr;
        check(carpool_client_reset_continue(c_, mask.data(), mask.size(), &obs));
        return {obs, spec_.num_envs * spec_.obs_dim};
    }

    /// Steps every env with `actions` (N × action_dim).
    StepResult step(std::span<const float> actions) {
        carpool_step_result r{};
        check(carpool_client_step(c_, actions.data(), actions.size(), &r));
        return StepResult(r);
    }
    /// Sends a step of envs first_env .. first_env + actions.size() / action_dim alone.
    void send_step_envs(std::size_t first_env, std::span<const float> actions) {
        check(carpool_client_send_step_envs(c_, first_env, actions.data(), actions.size()));
    }
    /// Receives the oldest step-envs reply in flight.
    StepResult recv_step_envs() {
        carpool_step_result r{};
        check(carpool_client_recv_step_envs(c_, &r));
        return StepResult(r);
    }
    /// send_step_envs then recv_step_envs.
    StepResult step_envs(std::size_t first_env, std::span<const float> actions) {
        carpool_step_result r{};
        check(carpool_client_step_envs(c_, first_env, actions.data(), actions.size(), &r));
        return StepResult(r);
    }
    std::size_t step_envs_in_flight() const noexcept { return carpool_client_step_envs_in_flight(c_); }

    /// Every env's physical parameters, N × n_params, row-major.
    std::vector<double> get_params() {
        std::vector<double> p(spec_.num_envs * spec_.n_params);
        check(carpool_client_get_params(c_, p.data(), p.size()));
        return p;
    }

    /// Ends the session (the object stays; later calls throw CLOSED).
    void close() { check(carpool_client_close(c_)); }

    /// The C handle (owned by this object).
    carpool_client *get() const noexcept { return c_; }

  private:
    explicit Client(carpool_client *c) : c_(c) {
        carpool_status st = carpool_client_spec(c_, &spec_);
        if (st != CARPOOL_STATUS_OK) {
            Error e(st, carpool_client_last_error(c_));
            carpool_client_free(c_);
            throw e;
        }
    }
    void check(carpool_status st) const {
        if (st != CARPOOL_STATUS_OK) {
            // A moved-from client has no handle: the C call said NULL_ARGUMENT.
            throw Error(st, c_ ? carpool_client_last_error(c_) : carpool_last_error());
        }
    }

    carpool_client *c_ = nullptr;
    carpool_spec spec_{};
};

} // namespace carpool

#endif // CARPOOL_HPP
