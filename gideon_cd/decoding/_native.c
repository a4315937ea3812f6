/* The state constraint's per-token inner loops in C (see native.py, which builds and loads this).
 *
 * Inside ``generate`` every logits-processor call starts with the CPU caches cold from the
 * forward pass, and each distinct Python, numpy or torch code path, and each scattered
 * Python object, it touches costs microseconds to fault back in. The processor's work each
 * token (read the sampled token, follow its text in the continuation trie, walk the
 * vocabulary trie along the continuation trie, write the allowed scores into the mask
 * buffer) is done here: in one call (step) for the common case of one row inside an
 * action, in pieces (read_int64, walk_vocab, mask_row) otherwise. They work on the same
 * continuation tries and caches as the pure-Python path, so both give the same masks;
 * decoding/state.py checks every precondition (device, dtype, contiguity) before it hands
 * an address over, and ids are bounds-checked against the row width here.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>
#if defined(__linux__)
#include <sys/mman.h>
#endif

/* read_int64(address, index) -> int: element ``index`` of a contiguous int64 buffer. */
static PyObject *read_int64(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "read_int64(address, index)");
        return NULL;
    }
    const int64_t *data = (const int64_t *)PyLong_AsVoidPtr(args[0]);
    Py_ssize_t index = PyLong_AsSsize_t(args[1]);
    if (PyErr_Occurred()) return NULL;
    return PyLong_FromLongLong(data[index]);
}

static int check_ids(const int64_t *ids, Py_ssize_t count, Py_ssize_t width) {
    for (Py_ssize_t k = 0; k < count; k++) {
        if (ids[k] < 0 || ids[k] >= width) {
            PyErr_Format(PyExc_IndexError, "token id %lld outside a row of %zd scores", (long long)ids[k], width);
            return -1;
        }
    }
    return 0;
}

/* write_row: target[i] = source[i] for i in ``allowed`` (bytes of int64 ids); -1 with an error set.
 *
 * ``target`` is a row of an all -inf buffer; ``previous`` (bytes of int64 ids) are the
 * positions it set last time and are put back to -inf first, unless they are ``allowed``
 * itself (the same object: overwritten anyway); ``None`` means the row's contents are
 * unknown, and the whole row is filled with -inf. Rows are float32, ``width`` long. */
static int write_row(const float *source, float *target, Py_ssize_t width, PyObject *allowed, PyObject *previous) {
    const int64_t *ids = (const int64_t *)PyBytes_AS_STRING(allowed);
    Py_ssize_t n_ids = PyBytes_GET_SIZE(allowed) / (Py_ssize_t)sizeof(int64_t);
    if (check_ids(ids, n_ids, width) < 0) return -1;
    if (previous == Py_None) {
        for (Py_ssize_t i = 0; i < width; i++) target[i] = -INFINITY;
    } else if (previous != allowed) {
        const int64_t *old = (const int64_t *)PyBytes_AS_STRING(previous);
        Py_ssize_t n_old = PyBytes_GET_SIZE(previous) / (Py_ssize_t)sizeof(int64_t);
        if (check_ids(old, n_old, width) < 0) return -1;
        for (Py_ssize_t k = 0; k < n_old; k++) target[old[k]] = -INFINITY;
    }
    for (Py_ssize_t k = 0; k < n_ids; k++) target[ids[k]] = source[ids[k]];
    return 0;
}

/* mask_row(source, target, width, allowed, previous): write_row from Python, rows by address. */
static PyObject *mask_row(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 5 || !PyBytes_Check(args[3]) || (args[4] != Py_None && !PyBytes_Check(args[4]))) {
        PyErr_SetString(PyExc_TypeError, "mask_row(source, target, width, allowed: bytes, previous: bytes | None)");
        return NULL;
    }
    const float *source = (const float *)PyLong_AsVoidPtr(args[0]);
    float *target = (float *)PyLong_AsVoidPtr(args[1]);
    Py_ssize_t width = PyLong_AsSsize_t(args[2]);
    if (PyErr_Occurred()) return NULL;
    if (write_row(source, target, width, args[3], args[4]) < 0) return NULL;
    Py_RETURN_NONE;
}

/* ---- the vocabulary trie ---------------------------------------------------------------------
 *
 * Every prefix of every token text is a node; node 0 is the empty prefix. Edges live in one
 * open-addressing hash table keyed by (parent node, character), so following a character
 * costs one probe into a compact array, and each node records the ids of the tokens spelled
 * exactly so and whether longer tokens start there. A few tens of MB for 150,000 tokens,
 * against the hundreds of MB of Python objects a dict-based table spreads over: inside
 * generate, with the caches cold, what a walk costs is the cache lines it touches. */

typedef struct {
    uint64_t key; /* (parent << 21 | character) + 1; 0 marks an empty slot */
    int64_t target;
} Edge;

typedef struct {
    int64_t id_start; /* into ids */
    int32_t id_count;
    int32_t longer; /* whether longer tokens start here */
} Node;

typedef struct {
    Edge *edges;
    uint64_t edge_mask;
    int edge_shift;
    Node *nodes;
    int64_t n_nodes;
    int64_t *ids;
    int64_t n_ids;
} VocabTrie;

#define TRIE_CAPSULE "gideon_cd.VocabTrie"

static uint64_t edge_key(int64_t parent, Py_UCS4 ch) { return (((uint64_t)parent << 21) | (uint64_t)ch) + 1; }

static uint64_t edge_slot(const VocabTrie *trie, uint64_t key) {
    return (key * 0x9E3779B97F4A7C15ULL) >> trie->edge_shift;
}

static int64_t trie_child(const VocabTrie *trie, int64_t parent, Py_UCS4 ch) {
    uint64_t key = edge_key(parent, ch);
    for (uint64_t slot = edge_slot(trie, key);; slot = (slot + 1) & trie->edge_mask) {
        const Edge *edge = &trie->edges[slot];
        if (edge->key == key) return edge->target;
        if (edge->key == 0) return -1;
    }
}

/* Ask for 2 MB pages over the whole pages inside [start, start + size), where the kernel offers
 * them (Linux transparent huge pages in madvise mode): a walk's probes land anywhere in tens
 * of MB, and with 4 kB pages nearly every probe is a TLB miss as well as a cache miss. Must
 * run before the memory is first written. A hint only: nothing changes where it is refused. */
static void advise_huge_pages(void *start, size_t size) {
#if defined(__linux__) && defined(MADV_HUGEPAGE)
    const uintptr_t huge = (uintptr_t)2 << 20;
    uintptr_t begin = ((uintptr_t)start + huge - 1) & ~(huge - 1), end = ((uintptr_t)start + size) & ~(huge - 1);
    if (end > begin) (void)madvise((void *)begin, end - begin, MADV_HUGEPAGE);
#else
    (void)start;
    (void)size;
#endif
}

static void trie_free(VocabTrie *trie) {
    if (trie == NULL) return;
    PyMem_RawFree(trie->edges);
    PyMem_RawFree(trie->nodes);
    PyMem_RawFree(trie->ids);
    PyMem_RawFree(trie);
}

static void trie_capsule_free(PyObject *capsule) { trie_free(PyCapsule_GetPointer(capsule, TRIE_CAPSULE)); }

/* build_vocab_trie(strings: list[str], ids: list[tuple[int, ...]]) -> capsule: the trie of
 * distinct token texts ``strings`` (each a non-empty str) and the ids spelled as each. */
static PyObject *build_vocab_trie(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 2 || !PyList_Check(args[0]) || !PyList_Check(args[1]) ||
        PyList_GET_SIZE(args[0]) != PyList_GET_SIZE(args[1])) {
        PyErr_SetString(PyExc_TypeError, "build_vocab_trie(strings: list[str], ids: list[tuple[int, ...]])");
        return NULL;
    }
    PyObject *strings = args[0], *idsets = args[1];
    Py_ssize_t n = PyList_GET_SIZE(strings);
    int64_t bound = 1, total_ids = 0; /* nodes: at most one per character, plus the root */
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *text = PyList_GET_ITEM(strings, i), *tokens = PyList_GET_ITEM(idsets, i);
        if (!PyUnicode_Check(text) || !PyTuple_Check(tokens)) {
            PyErr_SetString(PyExc_TypeError, "strings must be str and ids tuples of ints");
            return NULL;
        }
        bound += PyUnicode_GET_LENGTH(text);
        total_ids += PyTuple_GET_SIZE(tokens);
    }
    VocabTrie *trie = PyMem_RawCalloc(1, sizeof(VocabTrie));
    if (trie == NULL) return PyErr_NoMemory();
    int bits = 4;
    while (((uint64_t)1 << bits) < (uint64_t)(bound + bound / 2)) bits++; /* load factor at most 2/3 */
    trie->edge_mask = ((uint64_t)1 << bits) - 1;
    trie->edge_shift = 64 - bits;
    trie->edges = PyMem_RawCalloc((size_t)1 << bits, sizeof(Edge));
    trie->nodes = PyMem_RawCalloc((size_t)bound, sizeof(Node));
    trie->ids = PyMem_RawMalloc((size_t)(total_ids > 0 ? total_ids : 1) * sizeof(int64_t));
    if (trie->edges == NULL || trie->nodes == NULL || trie->ids == NULL) {
        trie_free(trie);
        return PyErr_NoMemory();
    }
    advise_huge_pages(trie->edges, ((size_t)1 << bits) * sizeof(Edge));
    advise_huge_pages(trie->nodes, (size_t)bound * sizeof(Node));
    trie->n_nodes = 1;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *text = PyList_GET_ITEM(strings, i), *tokens = PyList_GET_ITEM(idsets, i);
        Py_ssize_t length = PyUnicode_GET_LENGTH(text);
        int64_t node = 0;
        for (Py_ssize_t k = 0; k < length; k++) {
            Py_UCS4 ch = PyUnicode_READ_CHAR(text, k);
            int64_t child = trie_child(trie, node, ch);
            if (child < 0) {
                uint64_t key = edge_key(node, ch), slot = edge_slot(trie, key);
                while (trie->edges[slot].key != 0) slot = (slot + 1) & trie->edge_mask;
                child = trie->n_nodes++;
                trie->edges[slot].key = key;
                trie->edges[slot].target = child;
                trie->nodes[node].longer = 1;
            }
            node = child;
        }
        Node *exact = &trie->nodes[node];
        exact->id_start = trie->n_ids;
        exact->id_count = (int32_t)PyTuple_GET_SIZE(tokens);
        for (Py_ssize_t k = 0; k < exact->id_count; k++) {
            long long id = PyLong_AsLongLong(PyTuple_GET_ITEM(tokens, k));
            if (id == -1 && PyErr_Occurred()) {
                trie_free(trie);
                return NULL;
            }
            trie->ids[trie->n_ids++] = id;
        }
    }
    PyObject *capsule = PyCapsule_New(trie, TRIE_CAPSULE, trie_capsule_free);
    if (capsule == NULL) trie_free(trie);
    return capsule;
}

/* One level of walk_vocab. Returns -1 on error. */
static int walk_level(const VocabTrie *trie, PyObject *pos, int64_t vnode, PyObject *found, PyObject *crossings) {
    Py_ssize_t it = 0;
    PyObject *ch, *next;
    while (PyDict_Next(pos, &it, &ch, &next)) {
        if (!PyUnicode_Check(ch) || PyUnicode_GET_LENGTH(ch) != 1) {
            PyErr_SetString(PyExc_TypeError, "trie keys must be single characters");
            return -1;
        }
        int64_t child = trie_child(trie, vnode, PyUnicode_READ_CHAR(ch, 0));
        if (child < 0) continue; /* no token text goes on with this character */
        const Node *info = &trie->nodes[child];
        if (info->id_count > 0) {
            Py_ssize_t size = PyByteArray_GET_SIZE(found), extra = (Py_ssize_t)info->id_count * 8;
            if (PyByteArray_Resize(found, size + extra) < 0) return -1;
            memcpy(PyByteArray_AS_STRING(found) + size, trie->ids + info->id_start, (size_t)extra);
        }
        if (!info->longer) continue;
        int status;
        if (PyDict_Check(next)) {
            status = walk_level(trie, next, child, found, crossings);
        } else { /* an action's end: longer tokens run on into the successor's trie */
            PyObject *pair = Py_BuildValue("(LO)", (long long)child, next);
            status = pair == NULL ? -1 : PyList_Append(crossings, pair);
            Py_XDECREF(pair);
        }
        if (status < 0) return -1;
    }
    return 0;
}

/* walk_vocab(trie, pos, vnode, found) -> crossings.
 *
 * Appends to ``found`` (a bytearray of int64 ids) every token whose text, continuing the
 * prefix at vocabulary node ``vnode``, is a path from the continuation-trie position ``pos``
 * (a dict of character -> dict or action end). Returns the ``(vnode, action_end)`` pairs
 * where longer tokens run past an action's end, for the caller to continue in the
 * successor node's trie. */
static PyObject *walk_vocab(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 4 || !PyDict_Check(args[1]) || !PyByteArray_Check(args[3])) {
        PyErr_SetString(PyExc_TypeError, "walk_vocab(trie, pos: dict, vnode: int, found: bytearray)");
        return NULL;
    }
    const VocabTrie *trie = PyCapsule_GetPointer(args[0], TRIE_CAPSULE);
    if (trie == NULL) return NULL;
    int64_t vnode = PyLong_AsLongLong(args[2]);
    if (vnode == -1 && PyErr_Occurred()) return NULL;
    if (vnode < 0 || vnode >= trie->n_nodes) {
        PyErr_SetString(PyExc_IndexError, "vocabulary node out of range");
        return NULL;
    }
    PyObject *crossings = PyList_New(0);
    if (crossings == NULL) return NULL;
    if (walk_level(trie, args[1], vnode, args[3], crossings) < 0) {
        Py_DECREF(crossings);
        return NULL;
    }
    return crossings;
}


/* step(ids, index, texts, pos, masks, allowed_type, trie, source, target, width, previous)
 *     -> (pos, allowed) | None
 *
 * One whole step of a single row inside an action, in one call: read the sampled token
 * (element ``index`` of the int64 buffer at ``ids``), follow its text ``texts[token]`` from
 * the continuation-trie position ``pos``, find the allowed ids at the new position (cached
 * in ``masks`` under the position's id, else walked and cached as ``allowed_type(raw)``),
 * and write them into the buffer row ``target`` as mask_row does with ``previous`` (the
 * ``raw`` bytes written last time, or None). Returns None, having changed nothing, whenever
 * the step needs Python: a token with no text (end of sequence, padding, special) or an
 * empty one, a character the trie does not continue with, an action's end inside the token,
 * a walk that runs past an action's end, or no allowed token. So the new position is always
 * one character or more inside an action, never an action's start (where Python decides
 * whether end of sequence is allowed). */
static PyObject *step(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 11 || !PyList_Check(args[2]) || !PyDict_Check(args[3]) || !PyDict_Check(args[4]) ||
        (args[10] != Py_None && !PyBytes_Check(args[10]))) {
        PyErr_SetString(PyExc_TypeError,
                        "step(ids, index, texts: list, pos: dict, masks: dict, allowed_type, trie, source, target, "
                        "width, previous: bytes | None)");
        return NULL;
    }
    const int64_t *ids = (const int64_t *)PyLong_AsVoidPtr(args[0]);
    Py_ssize_t index = PyLong_AsSsize_t(args[1]);
    const float *source = (const float *)PyLong_AsVoidPtr(args[7]);
    float *target = (float *)PyLong_AsVoidPtr(args[8]);
    Py_ssize_t width = PyLong_AsSsize_t(args[9]);
    if (PyErr_Occurred()) return NULL;
    const VocabTrie *trie = PyCapsule_GetPointer(args[6], TRIE_CAPSULE);
    if (trie == NULL) return NULL;
    PyObject *texts = args[2], *pos = args[3], *masks = args[4];

    int64_t token = ids[index];
    if (token < 0 || token >= PyList_GET_SIZE(texts)) Py_RETURN_NONE;
    PyObject *text = PyList_GET_ITEM(texts, token);
    if (!PyUnicode_Check(text)) Py_RETURN_NONE;
    Py_ssize_t length = PyUnicode_GET_LENGTH(text);
    if (length == 0) Py_RETURN_NONE; /* the position stays put, perhaps at an action's start */
    for (Py_ssize_t k = 0; k < length; k++) {
        PyObject *ch = PyUnicode_FromOrdinal(PyUnicode_READ_CHAR(text, k));
        if (ch == NULL) return NULL;
        PyObject *next = PyDict_GetItemWithError(pos, ch); /* borrowed */
        Py_DECREF(ch);
        if (next == NULL) {
            if (PyErr_Occurred()) return NULL;
            Py_RETURN_NONE; /* the constraint never allowed this token */
        }
        if (!PyDict_Check(next)) Py_RETURN_NONE; /* an action ends inside the token */
        pos = next;
    }

    PyObject *key = PyLong_FromVoidPtr(pos); /* id(pos), as the Python path keys masks */
    if (key == NULL) return NULL;
    PyObject *allowed = PyDict_GetItemWithError(masks, key);
    if (allowed != NULL) {
        Py_INCREF(allowed);
    } else {
        if (PyErr_Occurred()) goto fail_key;
        PyObject *found = PyByteArray_FromStringAndSize(NULL, 0), *crossings = PyList_New(0);
        int status = (found == NULL || crossings == NULL) ? -1 : walk_level(trie, pos, 0, found, crossings);
        int simple = status == 0 && PyList_GET_SIZE(crossings) == 0 && PyByteArray_GET_SIZE(found) > 0;
        PyObject *raw = simple ? PyBytes_FromStringAndSize(PyByteArray_AS_STRING(found), PyByteArray_GET_SIZE(found))
                               : NULL;
        Py_XDECREF(found);
        Py_XDECREF(crossings);
        if (status < 0) goto fail_key;
        if (!simple) {
            Py_DECREF(key);
            Py_RETURN_NONE;
        }
        if (raw == NULL) goto fail_key;
        allowed = PyObject_CallOneArg(args[5], raw);
        Py_DECREF(raw);
        if (allowed == NULL) goto fail_key;
        if (PyDict_SetItem(masks, key, allowed) < 0) {
            Py_DECREF(allowed);
            goto fail_key;
        }
    }
    Py_DECREF(key);
    PyObject *raw = PyObject_GetAttrString(allowed, "raw");
    if (raw == NULL || !PyBytes_Check(raw)) {
        if (raw != NULL) PyErr_SetString(PyExc_TypeError, "allowed.raw must be bytes");
        Py_XDECREF(raw);
        Py_DECREF(allowed);
        return NULL;
    }
    int written = write_row(source, target, width, raw, args[10]);
    Py_DECREF(raw);
    if (written < 0) {
        Py_DECREF(allowed);
        return NULL;
    }
    PyObject *result = PyTuple_Pack(2, pos, allowed);
    Py_DECREF(allowed);
    return result;

fail_key:
    Py_DECREF(key);
    return NULL;
}

static PyMethodDef methods[] = {
    {"read_int64", (PyCFunction)(void (*)(void))read_int64, METH_FASTCALL, "Element of an int64 buffer."},
    {"mask_row", (PyCFunction)(void (*)(void))mask_row, METH_FASTCALL, "Copy allowed scores into a -inf row."},
    {"build_vocab_trie", (PyCFunction)(void (*)(void))build_vocab_trie, METH_FASTCALL, "The vocabulary trie."},
    {"walk_vocab", (PyCFunction)(void (*)(void))walk_vocab, METH_FASTCALL, "Tokens spelling a trie path."},
    {"step", (PyCFunction)(void (*)(void))step, METH_FASTCALL, "One row's whole step inside an action."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_gideon_native", NULL, -1, methods};

PyMODINIT_FUNC PyInit__gideon_native(void) { return PyModule_Create(&module); }
