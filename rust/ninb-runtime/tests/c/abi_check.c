/* The C ABI from C: one good in-between and every refused input of the contract (an error code
 * and a message, nothing written). Built and run by tests/c_abi.rs:
 *
 *     abi_check MODEL_DIR TRUNCATED_MODEL_DIR KEYS_JSON OTHER_SKELETON_KEYS_JSON RIG_KEYS_JSON RIG_MAP_JSON
 *               RIG_JOINTS MODEL_MAP_JSON OUT_DIR
 *
 * RIG_KEYS_JSON holds keys on another humanoid rig (RIG_JOINTS joints), RIG_MAP_JSON its joint
 * map, MODEL_MAP_JSON the model skeleton's (a map for another skeleton than the keys').
 * Exit status 0 when every check holds; otherwise the failed check on stderr. */
#include "ninb_runtime.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static int failures = 0;

#define CHECK(cond, what)                                                    \
    do {                                                                     \
        if (!(cond)) {                                                       \
            fprintf(stderr, "FAIL %s (line %d): %s\n", what, __LINE__,       \
                    ninb_rt_last_error());                                   \
            failures++;                                                      \
        }                                                                    \
    } while (0)

static char *slurp(const char *path) {
    FILE *f = fopen(path, "rb");
    if (!f) return NULL;
    fseek(f, 0, SEEK_END);
    long n = ftell(f);
    fseek(f, 0, SEEK_SET);
    char *s = malloc((size_t)n + 1);
    if (fread(s, 1, (size_t)n, f) != (size_t)n) n = 0;
    s[n] = '\0';
    fclose(f);
    return s;
}

static int exists(const char *path) {
    FILE *f = fopen(path, "rb");
    if (f) fclose(f);
    return f != NULL;
}

/* the text with the first occurrence of `from` replaced by `to` */
static char *replace(const char *text, const char *from, const char *to) {
    const char *at = strstr(text, from);
    if (!at) return NULL;
    size_t head = (size_t)(at - text), n = strlen(text) - strlen(from) + strlen(to);
    char *s = malloc(n + 1);
    memcpy(s, text, head);
    strcpy(s + head, to);
    strcat(s, at + strlen(from));
    return s;
}

/* a refused request: the code, a message, no file and untouched arrays */
static void refused_map(NinbRt *rt, const char *keys, const char *map, const NinbRtOptions *o, const char *out,
                        int want, const char *what) {
    float rot[4] = {7, 7, 7, 7}, root[3] = {7, 7, 7};
    size_t n = 12345;
    int rc = ninb_rt_inbetween_bvh(rt, keys, map, o, out);
    CHECK(rc == want, what);
    CHECK(strlen(ninb_rt_last_error()) > 0, what);
    CHECK(!exists(out), what);
    if (rt) {
        /* capacity 0: a refusal must come before the capacity check could write anything */
        rc = ninb_rt_inbetween(rt, keys, map, o, rot, root, 0, 1, &n);
        CHECK(rc != NINB_RT_OK, what);
        CHECK(n == 12345 && rot[0] == 7 && root[2] == 7, what);
    }
}

static void refused(NinbRt *rt, const char *keys, const NinbRtOptions *o, const char *out, int want,
                    const char *what) {
    refused_map(rt, keys, NULL, o, out, want, what);
}

int main(int argc, char **argv) {
    if (argc != 10) {
        fprintf(stderr, "usage: abi_check MODEL TRUNCATED_MODEL KEYS OTHER_KEYS RIG_KEYS RIG_MAP RIG_JOINTS MODEL_MAP OUT_DIR\n");
        return 2;
    }
    const char *model = argv[1], *truncated = argv[2], *out_dir = argv[9];
    char *keys = slurp(argv[3]), *other = slurp(argv[4]), *rig_keys = slurp(argv[5]), *rig_map = slurp(argv[6]),
         *model_map = slurp(argv[8]);
    size_t rig_joints = (size_t)atoi(argv[7]);
    if (!keys || !other || !rig_keys || !rig_map || !model_map || rig_joints == 0) {
        fprintf(stderr, "cannot read the keys\n");
        return 2;
    }
    char out[4096], good[4096];
    snprintf(out, sizeof out, "%s/refused.bvh", out_dir);
    snprintf(good, sizeof good, "%s/good.bvh", out_dir);

    /* null pointers */
    NinbRt *rt = NULL;
    CHECK(ninb_rt_load(NULL, &rt) == NINB_RT_EARG && rt == NULL, "load(NULL)");
    CHECK(ninb_rt_load(model, NULL) == NINB_RT_EARG, "load(out=NULL)");
    refused(NULL, keys, NULL, out, NINB_RT_EARG, "inbetween_bvh(rt=NULL)");
    ninb_rt_free(NULL);

    /* a truncated graph, a missing folder */
    CHECK(ninb_rt_load(truncated, &rt) == NINB_RT_EMODEL && rt == NULL, "load(truncated)");
    CHECK(strstr(ninb_rt_last_error(), "checksum") != NULL, "truncated: message names the checksum");
    CHECK(ninb_rt_load("/nonexistent/ninb-export", &rt) == NINB_RT_EMODEL && rt == NULL, "load(missing)");

    CHECK(ninb_rt_load(model, &rt) == NINB_RT_OK && rt != NULL, "load(model)");
    if (!rt) return 1;
    uint32_t window = 0, joints = 0, latent = 0;
    double fps = 0;
    CHECK(ninb_rt_model_info(rt, &window, &joints, &latent, &fps) == NINB_RT_OK && window > 0 && joints > 0 &&
              latent > 0 && latent < 4096 && fps > 0,
          "model_info");
    CHECK(ninb_rt_model_info(rt, NULL, &joints, &latent, &fps) == NINB_RT_EARG, "model_info(NULL)");

    refused(rt, NULL, NULL, out, NINB_RT_EARG, "keys_json=NULL");
    CHECK(ninb_rt_inbetween_bvh(rt, keys, NULL, NULL, NULL) == NINB_RT_EARG, "out_bvh=NULL");
    refused(rt, other, NULL, out, NINB_RT_EKEYS, "keys on another skeleton");
    CHECK(strstr(ninb_rt_last_error(), "skeleton") != NULL, "another skeleton: message");
    refused(rt, "{\"format\": \"ninb-keyframes\"", NULL, out, NINB_RT_EKEYS, "truncated JSON");

    /* NaN in the keys (JSON has no NaN: the token is refused) and in the caller's noise */
    char *nan_keys = replace(keys, "\"root_position\": [", "\"root_position\": [NaN, ");
    CHECK(nan_keys != NULL, "test keys hold a root_position");
    refused(rt, nan_keys, NULL, out, NINB_RT_EKEYS, "NaN in the keys");
    float noise[4096];
    for (int i = 0; i < 4096; i++) noise[i] = 0.5f;
    noise[3] = NAN;
    NinbRtOptions o;
    memset(&o, 0, sizeof o);
    o.noise = noise;
    o.noise_len = 4096;
    refused(rt, keys, &o, out, NINB_RT_EARG, "noise of the wrong size");
    o.noise_len = latent;
    refused(rt, keys, &o, out, NINB_RT_EARG, "NaN in the noise");
    o.noise = NULL;
    refused(rt, keys, &o, out, NINB_RT_EARG, "noise NULL with a length");

    /* a key outside the window */
    char frame[64];
    snprintf(frame, sizeof frame, "\"frame\": %u", window + 5);
    char *late = replace(keys, "\"frame\": 120", frame);
    CHECK(late != NULL, "test keys hold frame 120");
    refused(rt, late, NULL, out, NINB_RT_EKEYS, "key outside the window");
    memset(&o, 0, sizeof o);
    o.length = 60; /* the keys reach past frame 60 */
    refused(rt, keys, &o, out, NINB_RT_EKEYS, "key outside a shorter length");
    o.length = window + 1;
    refused(rt, keys, &o, out, NINB_RT_EARG, "length over the window");
    memset(&o, 0, sizeof o);
    o.has_cfg = 1;
    o.cfg = NAN;
    refused(rt, keys, &o, out, NINB_RT_EARG, "cfg NaN");

    /* the good request, then the same path again without overwrite */
    memset(&o, 0, sizeof o);
    o.seed = 3;
    CHECK(ninb_rt_inbetween_bvh(rt, keys, NULL, &o, good) == NINB_RT_OK, "inbetween_bvh");
    CHECK(exists(good), "good.bvh written");
    CHECK(ninb_rt_inbetween_bvh(rt, keys, NULL, &o, good) == NINB_RT_EIO, "no overwrite");
    size_t n = 0;
    float *rot = malloc(sizeof(float) * window * joints * 4), *root = malloc(sizeof(float) * window * 3);
    CHECK(ninb_rt_inbetween(rt, keys, NULL, &o, rot, root, window, joints, &n) == NINB_RT_OK && n == window, "inbetween");
    int finite = 1;
    for (size_t i = 0; i < n * joints * 4; i++) finite &= isfinite(rot[i]);
    CHECK(finite, "finite rotations");
    CHECK(ninb_rt_inbetween(rt, keys, NULL, &o, rot, root, window - 1, joints, &n) == NINB_RT_EARG, "capacity too small");

    /* keys on another rig: refused without its map, with a map naming a joint the rig lacks, with
     * the map of another skeleton, with a map that is not JSON; then the good request */
    refused_map(rt, rig_keys, NULL, NULL, out, NINB_RT_EKEYS, "rig keys without a map");
    CHECK(strstr(ninb_rt_last_error(), "joint map") != NULL, "rig keys without a map: message names the map");
    char *missing = replace(rig_map, "\"hips\": \"", "\"hips\": \"Missing");
    CHECK(missing != NULL, "the rig's map names the hips");
    refused_map(rt, rig_keys, missing, NULL, out, NINB_RT_EKEYS, "map naming a missing joint");
    CHECK(strstr(ninb_rt_last_error(), "does not have") != NULL, "missing joint: message");
    refused_map(rt, rig_keys, model_map, NULL, out, NINB_RT_EKEYS, "map of another skeleton");
    refused_map(rt, rig_keys, "{\"roles\": ", NULL, out, NINB_RT_EKEYS, "map not JSON");
    char rig_good[4096];
    snprintf(rig_good, sizeof rig_good, "%s/rig.bvh", out_dir);
    CHECK(ninb_rt_inbetween_bvh(rt, rig_keys, rig_map, &o, rig_good) == NINB_RT_OK, "inbetween_bvh on the rig");
    CHECK(exists(rig_good), "rig.bvh written");
    float *rrot = malloc(sizeof(float) * window * rig_joints * 4);
    size_t before = n = 777;
    CHECK(ninb_rt_inbetween(rt, rig_keys, rig_map, &o, rrot, root, window, joints, &n) == NINB_RT_EARG && n == before,
          "rig arrays with the model's joint count");
    CHECK(ninb_rt_inbetween(rt, rig_keys, rig_map, &o, rrot, root, window, rig_joints, &n) == NINB_RT_OK && n == window,
          "inbetween on the rig");
    finite = 1;
    for (size_t i = 0; i < n * rig_joints * 4; i++) finite &= isfinite(rrot[i]);
    CHECK(finite, "finite rig rotations");
    free(rrot);
    free(missing);
    free(rig_keys);
    free(rig_map);
    free(model_map);

    ninb_rt_free(rt);
    free(rot);
    free(root);
    free(keys);
    free(other);
    free(nan_keys);
    free(late);
    if (failures) fprintf(stderr, "%d checks failed\n", failures);
    else printf("abi_check: all checks passed\n");
    return failures ? 1 : 0;
}
