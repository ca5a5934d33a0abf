/*
 * lane_keeping SERVICE [STEPS]
 *
 * Connects to `carpool serve --service SERVICE`, resets every env with seed 0 and steers
 * each with the proportional law
 *
 *     action = clamp(-(0.5 * e_y_m + 1.0 * e_psi_rad), -1, 1)
 *
 * (columns found by name in the spec; float32 arithmetic) for STEPS steps (default
 * 1000). Prints the sum of every reward (double, summed step by step and env by env in
 * index order) with %.17g as its last line. Exits 0, or 1 with the error on stderr.
 *
 * Build: make c-examples (or see docs/c-api.md).
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "carpool.h"

/* The column of observation NAME, or -1. */
static long obs_column(const carpool_spec *spec, const char *name) {
    for (size_t j = 0; j < spec->obs_dim; j++) {
        if (strcmp(spec->obs_names[j], name) == 0) {
            return (long)j;
        }
    }
    return -1;
}

static float clamp1(float u) {
    return u < -1.0f ? -1.0f : (u > 1.0f ? 1.0f : u);
}

/* Prints what failed and the client's message (or the thread's, before a client). */
static int fail(const char *what, carpool_status st, const carpool_client *client) {
    const char *msg = client ? carpool_client_last_error(client) : carpool_last_error();
    fprintf(stderr, "lane_keeping: %s failed (%s): %s\n", what, carpool_status_name(st), msg);
    return 1;
}

int main(int argc, char **argv) {
    if (argc < 2 || argc > 3) {
        fprintf(stderr, "usage: %s SERVICE [STEPS]\n", argv[0]);
        return 2;
    }
    long steps = argc == 3 ? strtol(argv[2], NULL, 10) : 1000;
    if (steps < 0) {
        fprintf(stderr, "lane_keeping: STEPS must be >= 0, got %s\n", argv[2]);
        return 2;
    }

    carpool_client *client = NULL;
    carpool_status st = carpool_connect(argv[1], NULL, &client);
    if (st != CARPOOL_STATUS_OK) {
        return fail("connect", st, NULL);
    }
    carpool_spec spec;
    st = carpool_client_spec(client, &spec);
    if (st != CARPOOL_STATUS_OK) {
        int rc = fail("spec", st, client);
        carpool_client_free(client);
        return rc;
    }
    long ey = obs_column(&spec, "e_y_m"), epsi = obs_column(&spec, "e_psi_rad");
    if (ey < 0 || epsi < 0 || spec.action_dim != 1) {
        fprintf(stderr, "lane_keeping: the server's task has no e_y_m/e_psi_rad observation or not one action\n");
        carpool_client_free(client);
        return 1;
    }

    const size_t n = spec.num_envs, d = spec.obs_dim;
    float *actions = malloc(n * sizeof *actions);
    const float *obs = NULL;
    int rc = 0;
    st = carpool_client_reset(client, 0, NULL, 0, &obs);
    if (st != CARPOOL_STATUS_OK) {
        rc = fail("reset", st, client);
        goto out;
    }
    double total = 0.0;
    for (long t = 0; t < steps; t++) {
        for (size_t i = 0; i < n; i++) {
            float u = -(0.5f * obs[i * d + (size_t)ey] + 1.0f * obs[i * d + (size_t)epsi]);
            actions[i] = clamp1(u);
        }
        carpool_step_result r;
        st = carpool_client_step(client, actions, n, &r);
        if (st != CARPOOL_STATUS_OK) {
            rc = fail("step", st, client);
            goto out;
        }
        for (size_t i = 0; i < n; i++) {
            total += (double)r.reward[i];
        }
        obs = r.obs; /* valid until the next call on the client */
    }
    st = carpool_client_close(client);
    if (st != CARPOOL_STATUS_OK) {
        rc = fail("close", st, client);
        goto out;
    }
    printf("%.17g\n", total);
out:
    free(actions);
    carpool_client_free(client);
    return rc;
}
