(define (problem blocksworld_3)
  (:domain blocksworld)
  (:objects
    b1 b2 b3 b4 - object)
  (:init
    (handempty)
    (ontable b2)
    (on b1 b2)
    (on b4 b1)
    (on b3 b4)
    (clear b3))
  (:goal (and (on b2 b4) (on b1 b2)))
)
