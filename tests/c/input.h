/*
 * The line reader of the C test drivers (driver.c, pid_driver.c): one
 * control period per input line.
 */
#ifndef EEAC_TEST_INPUT_H
#define EEAC_TEST_INPUT_H

#include <stdio.h>

/*
 * Reads one line from standard input: n floats into obs and then, if
 * target is not NULL, 3 doubles into target. Returns 1 for a line, 0 at
 * the end of the input, and -1 after saying on standard error where a
 * line went wrong.
 */
static int read_input(float *obs, int n, double *target)
{
    int k;
    for (k = 0; k < n; ++k) {
        if (scanf("%f", &obs[k]) != 1) {
            if (k == 0 && feof(stdin)) {
                return 0;
            }
            fprintf(stderr, "bad input at value %d of a line\n", k);
            return -1;
        }
    }
    for (k = 0; target != NULL && k < 3; ++k) {
        if (scanf("%lf", &target[k]) != 1) {
            fprintf(stderr, "bad input at target %d of a line\n", k);
            return -1;
        }
    }
    return 1;
}

#endif
