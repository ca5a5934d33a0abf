/*
 * shm_bench SERVICE [STEPS] [WARMUP] [SPIN_US]: the C client's step round trip, as
 * `carpool-shm-tool bench` measures the Rust client's (same actions, same quantiles).
 *
 * Connects (spinning SPIN_US µs before blocking on each reply), resets with seed 0,
 * steps WARMUP times, then times STEPS steps one by one; prints one JSON line:
 * {"client": "c-shm", "num_envs": N, "steps": S, "median_us": ..., "p99_us": ...,
 *  "env_steps_per_s": ...}
 */
#define _POSIX_C_SOURCE 200809L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "carpool.h"

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static int cmp_double(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static int fail(const char *what, carpool_status st, const carpool_client *c) {
    fprintf(stderr, "shm_bench: %s failed (%s): %s\n", what, carpool_status_name(st),
            c ? carpool_client_last_error(c) : carpool_last_error());
    return 1;
}

int main(int argc, char **argv) {
    if (argc < 2 || argc > 5) {
        fprintf(stderr, "usage: %s SERVICE [STEPS] [WARMUP] [SPIN_US]\n", argv[0]);
        return 2;
    }
    long steps = argc > 2 ? strtol(argv[2], NULL, 10) : 1000;
    long warmup = argc > 3 ? strtol(argv[3], NULL, 10) : steps / 10 + 10;
    long spin_us = argc > 4 ? strtol(argv[4], NULL, 10) : 0;
    if (steps < 1 || warmup < 0 || spin_us < 0) {
        fprintf(stderr, "shm_bench: STEPS must be >= 1, WARMUP and SPIN_US >= 0\n");
        return 2;
    }
    carpool_connect_options o = carpool_connect_options_default();
    o.spin_us = (uint32_t)spin_us;
    carpool_client *c = NULL;
    carpool_status st = carpool_connect(argv[1], &o, &c);
    if (st != CARPOOL_STATUS_OK) {
        return fail("connect", st, NULL);
    }
    carpool_spec spec;
    carpool_client_spec(c, &spec);
    size_t n = spec.num_envs, na = n * spec.action_dim;
    float *actions = malloc(na * sizeof *actions);
    for (size_t i = 0; i < na; i++) {
        actions[i] = 0.02f * ((float)(i % 7) - 3.0f) / 3.0f; /* as carpool-shm-tool bench */
    }
    double *lat = malloc((size_t)steps * sizeof *lat);
    const float *obs = NULL;
    carpool_step_result r;
    int rc = 0;
    if ((st = carpool_client_reset(c, 0, NULL, 0, &obs)) != CARPOOL_STATUS_OK) {
        rc = fail("reset", st, c);
        goto out;
    }
    for (long k = 0; k < warmup; k++) {
        if ((st = carpool_client_step(c, actions, na, &r)) != CARPOOL_STATUS_OK) {
            rc = fail("step", st, c);
            goto out;
        }
    }
    volatile float sink = 0.0f;
    double t0 = now_s();
    for (long k = 0; k < steps; k++) {
        double t = now_s();
        if ((st = carpool_client_step(c, actions, na, &r)) != CARPOOL_STATUS_OK) {
            rc = fail("step", st, c);
            goto out;
        }
        sink = r.obs[0];
        lat[k] = (now_s() - t) * 1e6;
    }
    double total = now_s() - t0;
    (void)sink;
    qsort(lat, (size_t)steps, sizeof *lat, cmp_double);
    /* lat[round((len - 1) * p)], as the Rust bench. */
    double median = lat[(size_t)((double)(steps - 1) * 0.5 + 0.5)];
    double p99 = lat[(size_t)((double)(steps - 1) * 0.99 + 0.5)];
    printf("{\"client\": \"c-shm\", \"num_envs\": %zu, \"steps\": %ld, \"median_us\": %.2f, \"p99_us\": %.2f, "
           "\"env_steps_per_s\": %.1f}\n",
           n, steps, median, p99, (double)n * (double)steps / total);
    carpool_client_close(c);
out:
    free(lat);
    free(actions);
    carpool_client_free(c);
    return rc;
}
