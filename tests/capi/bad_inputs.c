/*
 * bad_inputs SERVICE [SAME_STEP_SERVICE]: the C API's answers to bad input, checked one
 * by one.
 *
 * SERVICE must be a `carpool serve --num-envs 16` server (autoreset next_step) that no
 * client uses; this program ends by stopping it (SIGSTOP, for a reply timeout) and then
 * killing it (SIGKILL, for a server that dies mid-session). SAME_STEP_SERVICE, if given,
 * a `--num-envs 16 --autoreset same_step` one: its results must carry final
 * observations. Each check prints a line;
 * the last line is "N passed, M failed"; exit 0 when none failed.
 *
 * Covered: NULL client, NULL buffers and out-pointers, wrong lengths, bad options and
 * names, a missing service (short timeout), a busy server, a step before reset, step-envs
 * misuse, calls after close, a reply timeout, a server killed mid-session.
 */
#define _POSIX_C_SOURCE 200809L
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/types.h>
#include <time.h>

#include "carpool.h"

enum { N = 16 };

static int passed = 0, failed = 0;

/* Checks that `got` is `want`; prints the line, with the client's (or thread's) message. */
static void check(const char *what, carpool_status got, carpool_status want, const carpool_client *c) {
    const char *msg = got == CARPOOL_STATUS_OK ? "" : (c ? carpool_client_last_error(c) : carpool_last_error());
    if (got == want) {
        passed++;
        printf("ok   %-58s %s  %s\n", what, carpool_status_name(got), msg);
    } else {
        failed++;
        printf("FAIL %-58s got %s, want %s  %s\n", what, carpool_status_name(got), carpool_status_name(want), msg);
    }
}

/* Checks a condition that is not a status. */
static void check_true(const char *what, int cond) {
    if (cond) {
        passed++;
        printf("ok   %s\n", what);
    } else {
        failed++;
        printf("FAIL %s\n", what);
    }
}

static carpool_connect_options quick(double connect_timeout_s, double reply_timeout_s) {
    carpool_connect_options o = carpool_connect_options_default();
    o.connect_timeout_s = connect_timeout_s;
    o.reply_timeout_s = reply_timeout_s;
    return o;
}

static void sleep_s(double s) {
    struct timespec ts = {(time_t)s, (long)((s - (double)(time_t)s) * 1e9)};
    nanosleep(&ts, NULL);
}

/* Calls without a server: NULL and bad arguments, a missing service. */
static void without_server(const char *service) {
    carpool_client *c = (carpool_client *)0x1; /* connect must overwrite it */
    check("connect(NULL service)", carpool_connect(NULL, NULL, &c), CARPOOL_STATUS_NULL_ARGUMENT, NULL);
    check_true("connect failure writes NULL to *out", c == NULL);
    check("connect(NULL out)", carpool_connect(service, NULL, NULL), CARPOOL_STATUS_NULL_ARGUMENT, NULL);
    carpool_connect_options o = quick(-1.0, 1.0);
    check("connect(connect_timeout_s = -1)", carpool_connect(service, &o, &c), CARPOOL_STATUS_INVALID_ARGUMENT, NULL);
    o = quick(1.0, NAN);
    check("connect(reply_timeout_s = NaN)", carpool_connect(service, &o, &c), CARPOOL_STATUS_INVALID_ARGUMENT, NULL);
    o = quick(0.2, 1.0);
    check("connect(service not UTF-8)", carpool_connect("bad\xff\xfe", &o, &c), CARPOOL_STATUS_INVALID_ARGUMENT,
          NULL);

    char missing[512];
    snprintf(missing, sizeof missing, "%s-missing", service);
    check("connect(missing service, 0.2 s)", carpool_connect(missing, &o, &c), CARPOOL_STATUS_NO_SERVER, NULL);
    check_true("  its message names the service", strstr(carpool_last_error(), missing) != NULL);
    check_true("  and *out is NULL", c == NULL);

    float a[N] = {0};
    double p[N];
    const float *obs = NULL;
    uint64_t seeds[N] = {0};
    carpool_step_result r;
    carpool_spec spec;
    check("spec(NULL client)", carpool_client_spec(NULL, &spec), CARPOOL_STATUS_NULL_ARGUMENT, NULL);
    check("reset(NULL client)", carpool_client_reset(NULL, 0, NULL, 0, &obs), CARPOOL_STATUS_NULL_ARGUMENT, NULL);
    check("reset_per_env(NULL client)", carpool_client_reset_per_env(NULL, seeds, N, NULL, 0, &obs),
          CARPOOL_STATUS_NULL_ARGUMENT, NULL);
    check("reset_continue(NULL client)", carpool_client_reset_continue(NULL, NULL, 0, &obs),
          CARPOOL_STATUS_NULL_ARGUMENT, NULL);
    check("step(NULL client)", carpool_client_step(NULL, a, N, &r), CARPOOL_STATUS_NULL_ARGUMENT, NULL);
    check("send_step_envs(NULL client)", carpool_client_send_step_envs(NULL, 0, a, 8), CARPOOL_STATUS_NULL_ARGUMENT,
          NULL);
    check("recv_step_envs(NULL client)", carpool_client_recv_step_envs(NULL, &r), CARPOOL_STATUS_NULL_ARGUMENT, NULL);
    check("step_envs(NULL client)", carpool_client_step_envs(NULL, 0, a, 8, &r), CARPOOL_STATUS_NULL_ARGUMENT, NULL);
    check("get_params(NULL client)", carpool_client_get_params(NULL, p, N), CARPOOL_STATUS_NULL_ARGUMENT, NULL);
    check("close(NULL client)", carpool_client_close(NULL), CARPOOL_STATUS_NULL_ARGUMENT, NULL);
    check_true("step_envs_in_flight(NULL) == 0", carpool_client_step_envs_in_flight(NULL) == 0);
    carpool_client_free(NULL);
    check_true("free(NULL) returns", 1);
    check_true("client_last_error(NULL) is a message", strlen(carpool_client_last_error(NULL)) > 0);
    check_true("status_name(999) is UNKNOWN", strcmp(carpool_status_name(999), "CARPOOL_STATUS_UNKNOWN") == 0);
}

/* A connected session: bad buffers, a busy server, step-envs misuse, calls after close. */
static pid_t session(const char *service) {
    carpool_connect_options o = quick(10.0, 10.0);
    carpool_client *c = NULL;
    check("connect", carpool_connect(service, &o, &c), CARPOOL_STATUS_OK, NULL);
    if (c == NULL) {
        return 0;
    }
    carpool_spec spec;
    check("spec(NULL out)", carpool_client_spec(c, NULL), CARPOOL_STATUS_NULL_ARGUMENT, c);
    check("spec", carpool_client_spec(c, &spec), CARPOOL_STATUS_OK, c);
    check_true("spec: num_envs 16, action_dim 1", spec.num_envs == N && spec.action_dim == 1);
    size_t np = spec.num_envs * spec.n_params;

    carpool_client *other = NULL;
    carpool_connect_options o2 = quick(2.0, 2.0);
    check("second connect while one is connected", carpool_connect(service, &o2, &other), CARPOOL_STATUS_SERVER_BUSY,
          NULL);

    float a[N] = {0}, nan_a[N] = {0};
    nan_a[3] = NAN;
    carpool_step_result r;
    /* A session starts un-reset, as a new in-process env. */
    check("step before reset", carpool_client_step(c, a, N, &r), CARPOOL_STATUS_NOT_RESET, c);
    check_true("  its message says reset()", strstr(carpool_client_last_error(c), "reset()") != NULL);

    const float *obs = NULL;
    uint8_t mask[N] = {0};
    uint64_t seeds[N] = {0};
    check("reset(NULL obs)", carpool_client_reset(c, 0, NULL, 0, NULL), CARPOOL_STATUS_NULL_ARGUMENT, c);
    check("reset(NULL mask, mask_len 5)", carpool_client_reset(c, 0, NULL, 5, &obs), CARPOOL_STATUS_NULL_ARGUMENT, c);
    check("reset(mask_len 3)", carpool_client_reset(c, 0, mask, 3, &obs), CARPOOL_STATUS_WRONG_LENGTH, c);
    check("reset(all-zero mask)", carpool_client_reset(c, 0, mask, N, &obs), CARPOOL_STATUS_INVALID_INPUT, c);
    check("reset_per_env(NULL seeds)", carpool_client_reset_per_env(c, NULL, N, NULL, 0, &obs),
          CARPOOL_STATUS_NULL_ARGUMENT, c);
    check("reset_per_env(3 seeds)", carpool_client_reset_per_env(c, seeds, 3, NULL, 0, &obs),
          CARPOOL_STATUS_WRONG_LENGTH, c);
    mask[5] = 1;
    check("reset_continue(mask of env 5)", carpool_client_reset_continue(c, mask, N, &obs), CARPOOL_STATUS_OK, c);
    check("reset_per_env", carpool_client_reset_per_env(c, seeds, N, NULL, 0, &obs), CARPOOL_STATUS_OK, c);
    check("reset", carpool_client_reset(c, 0, NULL, 0, &obs), CARPOOL_STATUS_OK, c);
    check_true("reset wrote the observations' address", obs != NULL);

    check("step(NULL actions)", carpool_client_step(c, NULL, N, &r), CARPOOL_STATUS_NULL_ARGUMENT, c);
    check("step(15 actions)", carpool_client_step(c, a, N - 1, &r), CARPOOL_STATUS_WRONG_LENGTH, c);
    check("step(17 actions)", carpool_client_step(c, a, N + 1, &r), CARPOOL_STATUS_WRONG_LENGTH, c);
    check("step(NULL out)", carpool_client_step(c, a, N, NULL), CARPOOL_STATUS_NULL_ARGUMENT, c);
    check("step(a NaN action)", carpool_client_step(c, nan_a, N, &r), CARPOOL_STATUS_INVALID_INPUT, c);
    check("step", carpool_client_step(c, a, N, &r), CARPOOL_STATUS_OK, c);
    check_true("step result: 16 rows from env 0, no final_obs (next_step)",
               r.num_envs == N && r.first_env == 0 && r.obs && r.reward && r.terminated && r.truncated && r.terms &&
                   r.status && r.final_obs == NULL);

    check("send_step_envs(first_env 3)", carpool_client_send_step_envs(c, 3, a, 8), CARPOOL_STATUS_PROTOCOL, c);
    check("send_step_envs(first_env 16)", carpool_client_send_step_envs(c, 16, a, 8), CARPOOL_STATUS_PROTOCOL, c);
    check("send_step_envs(0 actions)", carpool_client_send_step_envs(c, 0, a, 0), CARPOOL_STATUS_WRONG_LENGTH, c);
    check("send_step_envs(NULL actions)", carpool_client_send_step_envs(c, 0, NULL, 8), CARPOOL_STATUS_NULL_ARGUMENT,
          c);
    check("recv_step_envs with none in flight", carpool_client_recv_step_envs(c, &r), CARPOOL_STATUS_PROTOCOL, c);
    check("send_step_envs(envs 0..8)", carpool_client_send_step_envs(c, 0, a, 8), CARPOOL_STATUS_OK, c);
    check("send_step_envs(envs 8..16)", carpool_client_send_step_envs(c, 8, a, 8), CARPOOL_STATUS_OK, c);
    check_true("2 step-envs in flight", carpool_client_step_envs_in_flight(c) == 2);
    /* More outstanding, and another request meanwhile: the replies in the way are received
       into copies first and handed out in order (docs/shm-protocol.md §8). */
    check("a third send_step_envs", carpool_client_send_step_envs(c, 0, a, 8), CARPOOL_STATUS_OK, c);
    check("send_step_envs(a NaN action)", carpool_client_send_step_envs(c, 0, nan_a, 8), CARPOOL_STATUS_INVALID_INPUT,
          c);
    check("step while step-envs are in flight", carpool_client_step(c, a, N, &r), CARPOOL_STATUS_OK, c);
    check_true("  3 step-envs still to receive", carpool_client_step_envs_in_flight(c) == 3);
    check("recv_step_envs(NULL out)", carpool_client_recv_step_envs(c, NULL), CARPOOL_STATUS_NULL_ARGUMENT, c);
    check("recv_step_envs (envs 0..8)", carpool_client_recv_step_envs(c, &r), CARPOOL_STATUS_OK, c);
    check_true("  its rows are envs 0..8", r.first_env == 0 && r.num_envs == 8);
    check("recv_step_envs (envs 8..16)", carpool_client_recv_step_envs(c, &r), CARPOOL_STATUS_OK, c);
    check_true("  its rows are envs 8..16", r.first_env == 8 && r.num_envs == 8);
    check("recv_step_envs (envs 0..8 again)", carpool_client_recv_step_envs(c, &r), CARPOOL_STATUS_OK, c);
    check_true("  its rows are envs 0..8", r.first_env == 0 && r.num_envs == 8);
    check("step_envs(envs 8..16)", carpool_client_step_envs(c, 8, a, 8, &r), CARPOOL_STATUS_OK, c);
    check_true("  its rows are envs 8..16, none in flight",
               r.first_env == 8 && r.num_envs == 8 && carpool_client_step_envs_in_flight(c) == 0);

    double *p = calloc(np + 1, sizeof *p);
    check("get_params(NULL out)", carpool_client_get_params(c, NULL, np), CARPOOL_STATUS_NULL_ARGUMENT, c);
    check("get_params(one value short)", carpool_client_get_params(c, p, np - 1), CARPOOL_STATUS_WRONG_LENGTH, c);
    check("get_params(one value over)", carpool_client_get_params(c, p, np + 1), CARPOOL_STATUS_WRONG_LENGTH, c);
    check("get_params", carpool_client_get_params(c, p, np), CARPOOL_STATUS_OK, c);
    check_true("  the parameters are finite", isfinite(p[0]) && isfinite(p[np - 1]));

    check("close", carpool_client_close(c), CARPOOL_STATUS_OK, c);
    check("step after close", carpool_client_step(c, a, N, &r), CARPOOL_STATUS_CLOSED, c);
    check_true("  its message says closed", strstr(carpool_client_last_error(c), "closed") != NULL);
    check("reset after close", carpool_client_reset(c, 0, NULL, 0, &obs), CARPOOL_STATUS_CLOSED, c);
    check("send_step_envs after close", carpool_client_send_step_envs(c, 0, a, 8), CARPOOL_STATUS_CLOSED, c);
    check("recv_step_envs after close", carpool_client_recv_step_envs(c, &r), CARPOOL_STATUS_CLOSED, c);
    check("get_params after close", carpool_client_get_params(c, p, np), CARPOOL_STATUS_CLOSED, c);
    check("close again", carpool_client_close(c), CARPOOL_STATUS_OK, c);
    check("spec after close", carpool_client_spec(c, &spec), CARPOOL_STATUS_OK, c);
    check_true("  its names are still readable", strcmp(spec.obs_names[0], "e_y_m") == 0);
    free(p);
    carpool_client_free(c);
    return (pid_t)spec.server_pid;
}

/* Connects, retrying while the server still holds the previous client's place. */
static carpool_status connect_retrying(const char *service, const carpool_connect_options *o, carpool_client **c) {
    carpool_status st = CARPOOL_STATUS_SERVER_BUSY;
    for (int i = 0; i < 50 && st == CARPOOL_STATUS_SERVER_BUSY; i++) {
        st = carpool_connect(service, o, c);
        if (st == CARPOOL_STATUS_SERVER_BUSY) {
            sleep_s(0.1);
        }
    }
    return st;
}

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* The server stopped (a reply timeout, a bounded free), then killed (it died
 * mid-session). */
static void dying_server(const char *service, pid_t pid) {
    carpool_connect_options o = quick(10.0, 0.3);
    carpool_client *c = NULL;
    check("connect after the first client closed", connect_retrying(service, &o, &c), CARPOOL_STATUS_OK, NULL);
    if (c == NULL) {
        return;
    }
    const float *obs = NULL;
    float a[N] = {0};
    carpool_step_result r;
    check("reset", carpool_client_reset(c, 0, NULL, 0, &obs), CARPOOL_STATUS_OK, c);

    kill(pid, SIGSTOP);
    check("step of a stopped server (reply timeout 0.3 s)", carpool_client_step(c, a, N, &r), CARPOOL_STATUS_TIMEOUT,
          c);
    kill(pid, SIGCONT);
    check("step after it continues (its late reply dropped)", carpool_client_step(c, a, N, &r), CARPOOL_STATUS_OK, c);
    kill(pid, SIGSTOP);
    double t0 = now_s();
    carpool_client_free(c);
    double freed_s = now_s() - t0;
    kill(pid, SIGCONT);
    printf("     (free with the server stopped took %.2f s)\n", freed_s);
    check_true("free with the server stopped returns within 3 s", freed_s < 3.0);

    c = NULL;
    check("connect again", connect_retrying(service, &o, &c), CARPOOL_STATUS_OK, NULL);
    if (c == NULL) {
        return;
    }
    check("reset", carpool_client_reset(c, 0, NULL, 0, &obs), CARPOOL_STATUS_OK, c);
    kill(pid, SIGKILL);
    sleep_s(0.2);
    check("step of a killed server", carpool_client_step(c, a, N, &r), CARPOOL_STATUS_SERVER_DIED, c);
    carpool_status again = carpool_client_step(c, a, N, &r);
    check("step again (SERVER_DIED or NOT_DELIVERED)",
          again == CARPOOL_STATUS_NOT_DELIVERED ? CARPOOL_STATUS_SERVER_DIED : again, CARPOOL_STATUS_SERVER_DIED, c);
    t0 = now_s();
    carpool_client_free(c);
    check_true("free of a client whose server died returns within 3 s", now_s() - t0 < 3.0);
}

/* A same_step server: its spec says so and step results carry final observations. */
static void same_step(const char *service) {
    carpool_connect_options o = quick(10.0, 10.0);
    carpool_client *c = NULL;
    check("connect (same_step server)", carpool_connect(service, &o, &c), CARPOOL_STATUS_OK, NULL);
    if (c == NULL) {
        return;
    }
    carpool_spec spec;
    check("spec", carpool_client_spec(c, &spec), CARPOOL_STATUS_OK, c);
    check_true("  autoreset SAME_STEP, has_final_obs",
               spec.autoreset == CARPOOL_AUTORESET_SAME_STEP && spec.has_final_obs);
    const float *obs = NULL;
    float a[N] = {0};
    carpool_step_result r;
    check("reset", carpool_client_reset(c, 0, NULL, 0, &obs), CARPOOL_STATUS_OK, c);
    check("step", carpool_client_step(c, a, N, &r), CARPOOL_STATUS_OK, c);
    check_true("  final_obs is there", r.final_obs != NULL && r.num_envs == N);
    check("step_envs(envs 8..16)", carpool_client_step_envs(c, 8, a, 8, &r), CARPOOL_STATUS_OK, c);
    check_true("  final_obs is there", r.final_obs != NULL && r.first_env == 8 && r.num_envs == 8);
    carpool_client_free(c);
}

int main(int argc, char **argv) {
    if (argc != 2 && argc != 3) {
        fprintf(stderr,
                "usage: %s SERVICE [SAME_STEP_SERVICE]  (`carpool serve --num-envs 16` servers; the first is "
                "stopped and killed)\n",
                argv[0]);
        return 2;
    }
    without_server(argv[1]);
    if (argc == 3) {
        same_step(argv[2]);
    }
    pid_t pid = session(argv[1]);
    if (pid > 0) {
        dying_server(argv[1], pid);
    } else {
        failed++;
        printf("FAIL no server pid: the timeout and killed-server checks did not run\n");
    }
    printf("%d passed, %d failed\n", passed, failed);
    return failed == 0 ? 0 : 1;
}
