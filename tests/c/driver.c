/*
 * Runs an exported eeac policy on observations read from standard input
 * and prints the duties, one control period per line.
 *
 * usage: driver [step|fresh] < observations.txt
 *
 * Each input line holds EEAC_POLICY_OBS_DIM floats (the whole observation)
 * for `eeac_policy`; with `step`, each line holds the whole observation too
 * but only its first EEAC_POLICY_BASE_OBS_DIM values are passed to
 * `eeac_policy_step`, which builds the rest from its state (reset before
 * the first line). A recurrent policy's `eeac_policy` is given the state it
 * returned on the line before (zeros before the first line: the lines are
 * one episode); with `fresh` it is given zeros on every line instead, as if
 * each line began an episode. A residual policy's lines hold the 3 target
 * rates (doubles, rad/s) after the observation, and its PID's state is
 * carried from line to line as the recurrent state is (zeros before the
 * first line; `fresh` zeroes only a recurrent state). Each output line holds
 * the 4 duties with 9 significant digits, which read back to the same
 * floats. A policy that reads the gyro's rate is given, in `step`, the
 * values of the line at EEAC_POLICY_RATE_AT as its rate.
 */
#include <stdio.h>
#include <string.h>

#include "eeac_policy.h"
#include "input.h"

/* eeac_policy_step's rate argument, with its comma, for a policy that reads it. */
#ifdef EEAC_POLICY_RATE_AT
#define RATE_ARG obs + EEAC_POLICY_RATE_AT,
#else
#define RATE_ARG
#endif

int main(int argc, char **argv)
{
    float obs[EEAC_POLICY_OBS_DIM];
    float duty[EEAC_POLICY_ACT_DIM];
    int stepping = argc > 1 && strcmp(argv[1], "step") == 0;
#ifdef EEAC_POLICY_H_DIM
    int fresh = argc > 1 && strcmp(argv[1], "fresh") == 0;
    float h[EEAC_POLICY_H_DIM];
    memset(h, 0, sizeof h);
#else
    if (argc > 1 && strcmp(argv[1], "fresh") == 0) {
        fprintf(stderr, "this policy is not recurrent: run without `fresh`\n");
        return 2;
    }
#endif
#ifdef EEAC_POLICY_PID_DIM
    double target[3];
    double pid[EEAC_POLICY_PID_DIM];
    int k;
    for (k = 0; k < EEAC_POLICY_PID_DIM; ++k) {
        pid[k] = 0.0;
    }
#endif
#ifdef EEAC_POLICY_BASE_OBS_DIM
    eeac_policy_state state;
    eeac_policy_reset(&state);
#else
    if (stepping) {
        fprintf(stderr, "this policy has no state: run without `step`\n");
        return 2;
    }
#endif
    for (;;) {
#ifdef EEAC_POLICY_PID_DIM
        int line = read_input(obs, EEAC_POLICY_OBS_DIM, target);
#else
        int line = read_input(obs, EEAC_POLICY_OBS_DIM, NULL);
#endif
        if (line <= 0) {
            return line < 0;
        }
#if defined(EEAC_POLICY_PID_DIM) && defined(EEAC_POLICY_H_DIM)
        if (stepping) {
            eeac_policy_step(&state, obs, RATE_ARG target, duty);
        } else {
            if (fresh) {
                memset(h, 0, sizeof h);
            }
            eeac_policy(obs, h, target, pid, duty, h, pid);
        }
#elif defined(EEAC_POLICY_PID_DIM)
        if (stepping) {
            eeac_policy_step(&state, obs, RATE_ARG target, duty);
        } else {
            eeac_policy(obs, target, pid, duty, pid);
        }
#elif defined(EEAC_POLICY_H_DIM)
        if (stepping) {
            eeac_policy_step(&state, obs, RATE_ARG duty);
        } else {
            if (fresh) {
                memset(h, 0, sizeof h);
            }
            eeac_policy(obs, h, duty, h);
        }
#elif defined(EEAC_POLICY_BASE_OBS_DIM)
        if (stepping) {
            eeac_policy_step(&state, obs, RATE_ARG duty);
        } else {
            eeac_policy(obs, duty);
        }
#else
        eeac_policy(obs, duty);
#endif
        printf("%.9g %.9g %.9g %.9g\n", duty[0], duty[1], duty[2], duty[3]);
    }
}
