; Courier: one van drives along a road of towns (either way) and carries any number of
; parcels. Not a bundled domain: the example of README "Your own domain".
(define (domain courier)
  (:requirements :strips :typing :disjunctive-preconditions)
  (:types town parcel)
  (:predicates
    (road ?a ?b - town)
    (van-at ?t - town)
    (at ?p - parcel ?t - town)
    (loaded ?p - parcel))

  (:action drive
    :parameters (?from ?to - town)
    :precondition (and (van-at ?from) (or (road ?from ?to) (road ?to ?from)))
    :effect (and (van-at ?to) (not (van-at ?from))))

  (:action load
    :parameters (?p - parcel ?t - town)
    :precondition (and (at ?p ?t) (van-at ?t))
    :effect (and (loaded ?p) (not (at ?p ?t))))

  (:action unload
    :parameters (?p - parcel ?t - town)
    :precondition (and (loaded ?p) (van-at ?t))
    :effect (and (at ?p ?t) (not (loaded ?p)))))
