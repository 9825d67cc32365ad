/*
 * Prints a model's variable table as JSON, for the builder that writes the
 * modelDescription.xml of each FMI version: the table lives only in the model.
 */
#include <stdio.h>

#include "pilead_model.h"

/* The describer links the model but never runs it. */
void log_message(Instance *inst, Status status, const char *category, const char *fmt, ...) {
    (void)inst;
    (void)status;
    (void)category;
    (void)fmt;
}

static void put_string(const char *s) {
    putchar('"');
    for (; s && *s; s++) {
        if (*s == '"' || *s == '\\') putchar('\\');
        putchar(*s);
    }
    putchar('"');
}

static void put_number(double x) {
    if (isnan(x))
        printf("null");
    else if (isinf(x))
        printf(x > 0 ? "Infinity" : "-Infinity");
    else
        printf("%.17g", x);
}

int main(void) {
    static const char *types[] = {"real", "boolean"};
    static const char *causalities[] = {"independent", "parameter", "calculatedParameter",
                                        "input",       "output",    "local"};
    static const char *variabilities[] = {"constant", "fixed", "tunable", "discrete",
                                          "continuous"};
    printf("{\"name\": ");
    put_string(model_name);
    printf(", \"description\": ");
    put_string(model_description);
    printf(", \"stop_time\": ");
    put_number(model_stop_time);
    printf(", \"step_size\": ");
    put_number(model_step_size);
    printf(", \"fixed_step\": %s", model_fixed_step ? "true" : "false");
    printf(", \"variables\": [");
    for (unsigned vr = 0; vr < model_n_variables; vr++) {
        const ModelVariable *v = &model_variables[vr];
        printf("%s\n {\"vr\": %u, \"name\": ", vr ? "," : "", vr);
        put_string(v->name);
        printf(", \"type\": \"%s\", \"causality\": \"%s\", \"variability\": \"%s\", \"unit\": ",
               types[v->type], causalities[v->causality], variabilities[v->variability]);
        put_string(v->unit);
        printf(", \"start\": ");
        put_number(v->start);
        printf(", \"min\": ");
        put_number(v->min);
        printf(", \"max\": ");
        put_number(v->max);
        printf(", \"description\": ");
        put_string(v->description);
        printf("}");
    }
    printf("],\n \"model_exchange\": %s, \"states\": [", model_exchange ? "true" : "false");
    for (unsigned j = 0; j < model_n_states; j++)
        printf("%s[%u, %u]", j ? ", " : "", model_state_vr[j], model_derivative_vr[j]);
    printf("], \"event_indicators\": [");
    for (unsigned j = 0; j < model_n_event_indicators; j++)
        printf("%s%u", j ? ", " : "", model_indicator_vr[j]);
    printf("]}\n");
    return 0;
}
