/* A thin shim over Debian's libapriltag, so that Rust sees plain types only and never the
 * library's structs: the detector with tag36h11, detection with pose, and a tag's pattern.
 * The C compiler, not hand-copied declarations, keeps the layouts right. */

#include <apriltag/apriltag.h>
#include <apriltag/apriltag_pose.h>
#include <apriltag/common/image_u8.h>
#include <apriltag/common/matd.h>
#include <apriltag/common/zarray.h>
#include <apriltag/tag36h11.h>
#include <stdlib.h>
#include <string.h>

/* One detection: its id, decoding quality, corners in pixels, and the tag's centre in the
 * camera frame (x right, y down, z forward, metres), as the pose estimate puts it. */
typedef struct {
    int id;
    int hamming;
    double margin;
    double corners[4][2];
    double position[3];
    double pose_error;
} forage_tag;

typedef struct {
    apriltag_detector_t *detector;
    apriltag_family_t *family;
} forage_detector;

void *forage_tags_open(int threads) {
    forage_detector *d = calloc(1, sizeof *d);
    if (!d) return NULL;
    d->family = tag36h11_create();
    d->detector = apriltag_detector_create();
    apriltag_detector_add_family(d->detector, d->family);
    d->detector->nthreads = threads;
    d->detector->quad_decimate = 1.0f; /* full resolution: small, far tags too */
    d->detector->refine_edges = true;
    return d;
}

void forage_tags_close(void *handle) {
    forage_detector *d = handle;
    if (!d) return;
    apriltag_detector_destroy(d->detector);
    tag36h11_destroy(d->family);
    free(d);
}

/* Detect in a grey image; at most `room` tags into `out`; returns how many were found. */
int forage_tags_detect(void *handle, const uint8_t *pixels, int width, int height, double tag_size, double fx,
                       double fy, double cx, double cy, forage_tag *out, int room) {
    forage_detector *d = handle;
    image_u8_t frame = {.width = width, .height = height, .stride = width, .buf = (uint8_t *)pixels};
    zarray_t *found = apriltag_detector_detect(d->detector, &frame);
    int n = zarray_size(found), kept = 0;
    for (int i = 0; i < n && kept < room; i++) {
        apriltag_detection_t *det;
        zarray_get(found, i, &det);
        forage_tag *tag = &out[kept++];
        tag->id = det->id;
        tag->hamming = det->hamming;
        tag->margin = det->decision_margin;
        memcpy(tag->corners, det->p, sizeof tag->corners);
        apriltag_detection_info_t info = {.det = det, .tagsize = tag_size, .fx = fx, .fy = fy, .cx = cx, .cy = cy};
        apriltag_pose_t pose;
        tag->pose_error = estimate_tag_pose(&info, &pose);
        for (int k = 0; k < 3; k++) tag->position[k] = MATD_EL(pose.t, k, 0);
        /* Debian's libapriltag does not export matd_destroy; a matd_t is one malloc'd
         * block (its data a flexible array member), which matd_destroy frees with free. */
        free(pose.R);
        free(pose.t);
    }
    apriltag_detections_destroy(found);
    return kept;
}

/* The pattern of tag `id`, one byte a cell (0 black, 255 white), the white border
 * included, row by row into `out` (room for `room` bytes); returns the side in cells, or
 * 0 for an id the family does not have. */
int forage_tags_pattern(int id, uint8_t *out, int room) {
    apriltag_family_t *family = tag36h11_create();
    int side = 0;
    if (id >= 0 && (uint32_t)id < family->ncodes) {
        image_u8_t *image = apriltag_to_image(family, id);
        side = image->width;
        if (side * side <= room) {
            for (int y = 0; y < side; y++) memcpy(out + y * side, image->buf + y * image->stride, (size_t)side);
        } else {
            side = 0;
        }
        image_u8_destroy(image);
    }
    tag36h11_destroy(family);
    return side;
}

/* How many ids the family has. */
int forage_tags_count(void) {
    apriltag_family_t *family = tag36h11_create();
    int count = (int)family->ncodes;
    tag36h11_destroy(family);
    return count;
}

/* The side of a tag's black square, in cells (what a tag's size measures). */
int forage_tags_border_cells(void) {
    apriltag_family_t *family = tag36h11_create();
    int cells = family->width_at_border;
    tag36h11_destroy(family);
    return cells;
}
