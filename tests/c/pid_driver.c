/*
 * Runs the residual PID of an exported eeac policy alone on observations
 * and target rates read from standard input and prints its duties, one
 * control period per line.
 *
 * usage: pid_driver < input.txt
 *
 * It includes the exported source itself (`eeac_policy.c`, found on the
 * include path) to reach its static `residual_pid`. Each input line holds
 * EEAC_POLICY_OBS_DIM floats (the whole observation, of which the PID reads
 * obs[0:3]) and then the 3 target rates (doubles, rad/s); the lines are one
 * episode, so the PID's state starts at zeros and is carried from line to
 * line. Each output line holds the PID's 4 duties with 9 significant
 * digits, which read back to the same floats.
 */
#include <stdio.h>

#include "eeac_policy.c"
#include "input.h"

int main(void)
{
    float obs[EEAC_POLICY_OBS_DIM];
    float duty[EEAC_POLICY_ACT_DIM];
    double target[3];
    double pid[EEAC_POLICY_PID_DIM];
    int k;
    for (k = 0; k < EEAC_POLICY_PID_DIM; ++k) {
        pid[k] = 0.0;
    }
    for (;;) {
        int line = read_input(obs, EEAC_POLICY_OBS_DIM, target);
        if (line <= 0) {
            return line < 0;
        }
        residual_pid(obs, target, pid, duty, pid);
        printf("%.9g %.9g %.9g %.9g\n", duty[0], duty[1], duty[2], duty[3]);
    }
}
